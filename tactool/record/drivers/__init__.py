"""Drivers by name; each module is imported only when a rig uses it (their libraries are optional extras)."""

from __future__ import annotations

import importlib

from tactool.record.drivers.base import DeviceSpec, Driver

# driver name -> module under tactool.record.drivers that has `make(spec) -> Driver`
MODULES = {"realsense": "realsense", "xense": "xense", "spacemouse": "spacemouse", "franka-bridge": "robot",
           "franky": "robot", "panda-py": "robot"}


def make_driver(spec: DeviceSpec) -> Driver:
    """The driver `spec` names (not opened). Simulated devices are made by `sim.SimRig`, not here."""
    if spec.driver not in MODULES:
        raise ValueError(f"unknown driver {spec.driver!r} for role {spec.role} (known: {', '.join(sorted(MODULES))}, "
                         "or sim)")
    module = importlib.import_module(f"tactool.record.drivers.{MODULES[spec.driver]}")
    driver: Driver = module.make(spec)
    return driver
