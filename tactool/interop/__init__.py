"""Datasets out to other layouts: the Dream-Tac authors' HDF5 episodes and tactool's folder format."""
