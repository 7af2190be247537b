"""`tactool gate`: recompute the contact gate on a dataset, measure codec error, calibrate m and s."""
