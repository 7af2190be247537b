"""`tactool record`: records the rig into one ROS2-profile MCAP file per episode, with the checks that make a
demonstration trustworthy at the moment it is taken. Devices sit behind `drivers.base.Driver`; the simulated
rig (drivers.sim) replays the synthetic generator through the same path."""
