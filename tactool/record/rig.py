"""The rig a recording uses: real devices from a rig file, or the simulated rig.

A rig file (YAML) lists the devices with the role each plays (docs/RECORD.md):

    version: 1
    operator: alice                      # default for --operator
    devices:
      - {driver: realsense, role: third_person, serial: "123622270811"}
      - {driver: realsense, role: wrist, serial: "123622271152"}
      - {driver: xense, role: tactile_left, serial: "OG000344"}
      - {driver: xense, role: tactile_right, serial: "OG000345"}
      - {driver: spacemouse, role: spacemouse}
      - {driver: franka-bridge, role: robot, options: {url: "http://172.16.0.1:8080"}}
    control:
      spacemouse: {start_stop: 0, discard: 1}   # button indices; default none (the buttons drive the gripper)
    teleop: {v_max: 0.15, w_max: 0.6}           # optional: the recorder drives the arm from the SpaceMouse

`driver: sim` entries make a simulated rig (all devices simulated), with `sim:` settings (task, scale,
seed, cue, compressed, drop_rate) and per-device `options: {stall_at: 1.0, stall_for: 0.5}`.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from tactool.errors import TactoolError
from tactool.record.drivers.base import ROLES, Clock, DeviceError, DeviceSpec, Driver, HostClock
from tactool.synth import SynthConfig


class RigError(TactoolError):
    """A rig file that cannot be used."""


@dataclass
class Rig:
    name: str
    drivers: list[Driver]
    clock: Clock = field(default_factory=HostClock)
    begin_episode: Callable[[int], None] = lambda index: None  # before the episode's file is opened
    go: Callable[[], None] = lambda: None  # once it records (the simulated devices start replaying)
    finished: Callable[[], bool] = lambda: False  # the devices have nothing more to give (simulated rig)
    default_task: Callable[[], str | None] = lambda: None
    operator: str | None = None
    control: dict[str, Any] = field(default_factory=dict)
    paced: bool = True  # messages arrive in real time (the simulated rig can replay faster)
    teleop: dict[str, Any] | None = None  # the SpaceMouse drives the robot (tactool.record.teleop)


def sim_rig(cfg: SynthConfig, roles: tuple[str, ...] | None = None, paced: bool = True,
            stalls: dict[str, tuple[float, float]] | None = None, operator: str | None = None,
            control: dict[str, Any] | None = None) -> Rig:
    from tactool.record.drivers.sim import SIM_ROLES, SimRig

    sim = SimRig(cfg, roles or SIM_ROLES, paced=paced, stalls=stalls)
    return Rig(name="simulated rig", drivers=list(sim.drivers), clock=sim.clock, begin_episode=sim.begin_episode,
               go=sim.go, finished=sim.finished, default_task=sim.default_task, operator=operator,
               control=control or {}, paced=paced)


def _fail(path: Path, where: str, why: str) -> RigError:
    return RigError(f"{path}: {where}: {why}")


def load_rig(path: Path, sim_defaults: SynthConfig | None = None, paced: bool = True) -> Rig:
    """The rig `path` describes; drivers are made (their libraries imported only when opened)."""
    from tactool.record.drivers import MODULES, make_driver

    try:
        doc = yaml.safe_load(Path(path).read_text())
    except (OSError, yaml.YAMLError) as err:
        raise RigError(f"{path}: cannot read the rig file: {err}") from err
    if not isinstance(doc, dict) or not isinstance(doc.get("devices"), list) or not doc["devices"]:
        raise _fail(path, "devices", "a rig file needs a non-empty `devices:` list")
    specs: list[DeviceSpec] = []
    for i, entry in enumerate(doc["devices"]):
        where = f"devices[{i}]"
        if not isinstance(entry, dict):
            raise _fail(path, where, "each device is a mapping with driver and role")
        driver, role = entry.get("driver"), entry.get("role")
        if driver not in (*MODULES, "sim"):
            raise _fail(path, where, f"unknown driver {driver!r} (known: {', '.join([*MODULES, 'sim'])})")
        if role not in ROLES:
            raise _fail(path, where, f"unknown role {role!r} (roles: {', '.join(ROLES)})")
        if any(s.role == role for s in specs):
            raise _fail(path, where, f"role {role} is already played by another device")
        options = entry.get("options") or {}
        if not isinstance(options, dict):
            raise _fail(path, where, "options must be a mapping")
        serial = entry.get("serial")
        specs.append(DeviceSpec(str(driver), str(role), None if serial is None else str(serial), options))
    control = doc.get("control") or {}
    operator = doc.get("operator")
    sims = [s for s in specs if s.driver == "sim"]
    if sims and len(sims) != len(specs):
        raise _fail(path, "devices", "simulated and real devices cannot be mixed in one rig")
    if sims:
        settings = doc.get("sim") or {}
        try:
            cfg = dataclasses.replace(sim_defaults or SynthConfig(scale=0.25), **settings)
        except TypeError as err:
            raise _fail(path, "sim", f"unknown setting ({err})") from err
        stalls = {s.role: (float(s.option("stall_at", 0.0)), float(s.option("stall_for", 0.0)))
                  for s in sims if s.option("stall_for", 0.0)}
        try:
            return sim_rig(cfg, tuple(s.role for s in sims), paced=paced, stalls=stalls, operator=operator,
                           control=control)
        except ValueError as err:
            raise _fail(path, "sim", str(err)) from err
    drivers: list[Driver] = []
    for i, s in enumerate(specs):
        try:
            drivers.append(make_driver(s))
        except (ValueError, DeviceError) as err:
            raise _fail(path, f"devices[{i}]", str(err)) from err
    teleop = doc.get("teleop")
    if teleop is not None:
        _check_teleop(path, teleop, specs)
    return Rig(name=str(path), drivers=drivers, operator=operator, control=control, teleop=teleop)


def _check_teleop(path: Path, teleop: Any, specs: list[DeviceSpec]) -> None:
    from tactool.record.teleop import SETTINGS

    if not isinstance(teleop, dict):
        raise _fail(path, "teleop", "a mapping of settings ({} for the defaults)")
    roles = {s.role for s in specs}
    if not {"robot", "spacemouse"} <= roles:
        raise _fail(path, "teleop", "needs a robot (franka-bridge, franky, panda-py) and a SpaceMouse among the "
                    "devices")
    for key, value in teleop.items():
        if key not in SETTINGS:
            raise _fail(path, "teleop", f"unknown setting {key!r} (known: {', '.join(SETTINGS)})")
        if isinstance(value, bool) or not isinstance(value, (int, float)) or value < 0:
            raise _fail(path, f"teleop.{key}", f"must be a number >= 0, not {value!r}")
