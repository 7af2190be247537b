"""What an episode's content depends on beyond its log: one value, with one JSON form and one reading of the
manifest, so that --resume (the staging folder's job.json), --append (the dataset's manifest), the cluster
plan and curate merge agree by construction on what "converted the same way" means."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from tactool.core.gate import GateParams
from tactool.core.phases import PhaseParams
from tactool.core.sync import SyncSettings
from tactool.dataset import meta
from tactool.files import jsonable


@dataclass(frozen=True)
class ConversionSettings:
    gate: GateParams = field(default_factory=GateParams)
    gate_resize: int | None = None  # N: rho on N x N frames; None: on the raw frames
    tactile_storage: str = "video"
    vcodec: str = "libsvtav1"
    crf: int | None = None
    phases: PhaseParams = field(default_factory=PhaseParams)
    sync: SyncSettings = field(default_factory=SyncSettings)
    action_mode: str = "auto"
    robot_type: str | None = None  # info.json's robot_type; None: what the log says (its driver), else "unknown"
    # what decides an episode beyond the writer: the mapping file's content, a forced task, salvage
    mapping_sha256: str | None = None
    urdf_sha256: str | None = None  # the URDF whose forward kinematics give the end-effector pose
    ee_link: str | None = None
    extras: tuple[str, ...] = ()  # kept of the robot state beyond the joints (wrench, effort)
    task: str | None = None
    salvage: bool = False
    image_size: tuple[int, int] | None = None  # every image view stored at (H, W); None: as recorded
    image_fit: str = "pad"
    state_with: tuple[str, ...] = ()  # appended to observation.state

    # the keys a dataset's manifest records, which --append compares
    RECORDED = ("gate", "gate_resize", "tactile_storage", "vcodec", "crf", "phases", "sync", "action_mode",
                "image_size", "image_fit", "state_with")

    def to_json(self) -> dict[str, Any]:
        """The JSON form (job.json of a resume, the cluster plan's settings)."""
        return jsonable({
            "gate": self.gate.to_dict(), "gate_resize": self.gate_resize,
            "tactile_storage": self.tactile_storage, "vcodec": self.vcodec, "crf": self.crf,
            "phases": self.phases.to_dict(), "sync": self.sync.to_dict(), "action_mode": self.action_mode,
            **({"robot_type": self.robot_type} if self.robot_type is not None else {}),
            "mapping_sha256": self.mapping_sha256, "task": self.task, "salvage": self.salvage,
            **({"urdf_sha256": self.urdf_sha256, "ee_link": self.ee_link} if self.urdf_sha256 else {}),
            **({"extras": list(self.extras)} if self.extras else {}),
            "image_size": list(self.image_size) if self.image_size else None,
            "image_fit": self.image_fit if self.image_size else None,
            "state_with": list(self.state_with),
        })

    def recorded_json(self) -> dict[str, Any]:
        """The part of to_json() that a manifest records."""
        full = self.to_json()
        return {k: full[k] for k in self.RECORDED}


def from_manifest(man: Mapping[str, Any]) -> dict[str, Any]:
    """What a dataset's manifest records of its settings, in the JSON form of ConversionSettings (None where
    it records nothing)."""
    gate = meta.gate_section(dict(man))
    return {
        "gate": gate.get("params"),
        "gate_resize": meta.gate_resize(dict(man)),
        "tactile_storage": man.get("tactile_storage"),
        "vcodec": (man.get("video") or {}).get("vcodec"),
        "crf": (man.get("video") or {}).get("crf"),
        "phases": gate.get("phases"),
        "sync": man.get("sync"),
        "action_mode": (man.get("action") or {}).get("mode"),
        "image_size": (man.get("images") or {}).get("size"),
        "image_fit": (man.get("images") or {}).get("fit"),
        "state_with": list(man.get("state_with") or []),
    }


def differences(old: Mapping[str, Any], new: Mapping[str, Any], then: str = "then", now: str = "now",
                skip_unknown: bool = False) -> list[str]:
    """One "key: old then, new now" line per key whose values differ; `skip_unknown` ignores keys `old`
    leaves None (a manifest that does not record them)."""
    keys = sorted(old.keys() | new.keys())
    return [f"{k}: {old.get(k)!r} {then}, {new.get(k)!r} {now}" for k in keys
            if old.get(k) != new.get(k) and not (skip_unknown and old.get(k) is None)]
