"""Conversion beyond one process: `convert --workers N` on one machine, and `tactool cluster` over the tasks
of datatrove's executors (local or Slurm)."""
