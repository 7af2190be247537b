"""Dataset curation: validate, filter, trim, split, merge and label LeRobot v3.0 datasets."""
