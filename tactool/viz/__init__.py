"""Episodes of datasets and raw logs in the Rerun viewer (`tactool view`)."""
