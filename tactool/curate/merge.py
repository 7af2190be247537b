"""`tactool curate merge A B C --out M`: several tactool datasets into one.

lerobot's aggregate_datasets joins data, videos (remuxed into shared files, never re-encoded), episode
metadata and tasks (the union). tactool then gives the data files back the schema lerobot's recorder writes
(tactool/dataset/assemble.py), folds meta/stats.json from the episodes' stats, renumbers the per-episode
records, recomputes the phases, and writes one manifest that lists every input's sources and keeps each
input's own provenance inside the merge's entry.
"""

from __future__ import annotations

import contextlib
import copy
import io
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from tactool.curate import provenance, rebuild
from tactool.curate.source import Source, load
from tactool.dataset.layout import INFO, decode_split, encode_split
from tactool.dataset.schema import CONTACT_GATE, EPISODE_META, MANIFEST
from tactool.errors import DatasetError


@dataclass
class MergeResult:
    out: Path
    inputs: list[Path]
    episodes: int
    frames: int
    offsets: list[int]  # first episode index of each input in the result
    tasks: list[str]
    splits: dict[str, str]


def check_mergeable(srcs: list[Source]) -> None:
    """Same fps, robot type and features (dtype, shape, names), and gates that mean the same thing."""
    from tactool.dataset.assemble import comparable

    a = srcs[0]
    fa = comparable(a.info["features"])
    for b in srcs[1:]:
        for what in ("fps", "robot_type"):
            if a.info.get(what) != b.info.get(what):
                raise DatasetError(f"{b.root}: {what} {b.info.get(what)!r} differs from {a.root}'s "
                                   f"{a.info.get(what)!r}")
        fb = comparable(b.info["features"])
        for key in sorted(fa.keys() | fb.keys()):
            if key not in fb:
                raise DatasetError(f"{b.root}: has no feature {key!r}, which {a.root} has")
            if key not in fa:
                raise DatasetError(f"{b.root}: has the feature {key!r}, which {a.root} lacks")
            if fa[key] != fb[key]:
                diff = [f"{p} {fb[key][p]!r} vs {fa[key][p]!r}" for p in fa[key] if fa[key][p] != fb[key][p]]
                raise DatasetError(f"{b.root}: feature {key!r} differs from {a.root}'s ({'; '.join(diff)})")
        ra, rb = recorded(a.manifest), recorded(b.manifest)
        for what, key in (("gate parameters", "gate"), ("gate source", "computed_from"),
                          ("contact phase thresholds", "phases"), ("action mode", "action_mode")):
            va, vb = ra[key], rb[key]
            if va is not None and vb is not None and va != vb:
                raise DatasetError(f"{b.root}: {what} {vb!r} differ from {a.root}'s {va!r}; the merged columns "
                                   "would mean two things (`tactool gate` one of them with the other's settings)")


def recorded(man: dict[str, Any]) -> dict[str, Any]:
    """What a manifest records of how its gate and actions were made (tactool.dataset.settings' reading)."""
    from tactool.dataset.meta import gate_section
    from tactool.dataset.settings import from_manifest

    return {**from_manifest(man), "computed_from": gate_section(man).get("computed_from")}


def merge_datasets(inputs: list[Path], out: Path, *, overwrite: bool = False,
                   progress: rebuild.Progress | None = None) -> MergeResult:
    from lerobot.datasets.aggregate import aggregate_datasets

    from tactool.dataset import meta
    from tactool.dataset.assemble import restore_data_schema, write_phases
    from tactool.dataset.lerobot_compat import quiet_encoders
    from tactool.dataset.publish import building, check_target
    from tactool.files import write_json

    say = progress or (lambda _msg: None)
    if len(inputs) < 2:
        raise DatasetError("merge needs at least two datasets")
    srcs = [load(p) for p in inputs]
    seen: dict[Path, Path] = {}
    for s in srcs:
        r = s.root.resolve()
        if r in seen:
            raise DatasetError(f"{s.root}: given twice (also as {seen[r]})")
        seen[r] = s.root
    check_mergeable(srcs)
    target = out
    for s in srcs:
        target = check_target(s.root, out, in_place=False, overwrite=overwrite)
    offsets = []
    n = 0
    for s in srcs:
        offsets.append(n)
        n += s.n
    quiet_encoders()  # the muxer's notes on every joined video are not for the terminal
    with building(target, "merge", "the merged dataset", create=False) as pub:
        staging = pub.staging
        say("aggregate")
        # lerobot draws tqdm bars on stderr for every input; the command shows its own progress
        try:
            with contextlib.redirect_stderr(io.StringIO()):
                aggregate_datasets([f"local/{s.root.name}" for s in srcs], f"local/{target.name}",
                                   roots=[s.root for s in srcs], aggr_root=staging)
        except ValueError as err:  # aggregate_datasets' own checks
            raise DatasetError(f"{target}: lerobot cannot merge these datasets: {err}") from err
        say("sidecars")
        restore_data_schema(staging)
        rebuild.write_folded_stats(staging, rebuild.episode_stats(staging), {})
        splits = _splits(srcs, offsets)
        info = meta.info(staging)
        info["splits"] = splits
        write_json(staging / INFO, info, "lerobot")
        for s, o in zip(srcs, offsets, strict=True):
            for e, rec in s.meta.items():
                write_json(staging / EPISODE_META.format(index=e + o), {**copy.deepcopy(rec), "episode_index": e + o})
        write_json(staging / MANIFEST, _manifest(srcs, offsets, inputs, overwrite))
        if CONTACT_GATE in srcs[0].info["features"]:
            write_phases(staging, srcs[0].phase_params())
        tasks = meta.tasks(staging)
    return MergeResult(target, [s.root for s in srcs], n, sum(int(s.info["total_frames"]) for s in srcs),
                       offsets, tasks, splits)


def _splits(srcs: list[Source], offsets: list[int]) -> dict[str, str]:
    """Each input's splits, shifted by its offset and joined by name; an input without splits is train."""
    joined: dict[str, list[int]] = {}
    for s, o in zip(srcs, offsets, strict=True):
        given = s.info.get("splits") or {"train": f"0:{s.n}"}
        for name, text in given.items():
            try:
                joined.setdefault(name, []).extend(e + o for e in decode_split(str(text)))
            except ValueError as err:
                raise DatasetError(f"{s.root / INFO}: split {name!r} = {text!r}: {err}") from err
    return {k: encode_split(v) for k, v in joined.items() if v}


def _manifest(srcs: list[Source], offsets: list[int], inputs: list[Path], overwrite: bool) -> dict[str, Any]:
    first = srcs[0].manifest
    man: dict[str, Any] = {k: copy.deepcopy(v) for k, v in first.items()
                           if k not in ("provenance", "history", "sources", "rejected", "created_utc")}
    man["created_utc"] = provenance.now_utc()
    man["sources"] = [{**x, "episode_index": int(x["episode_index"]) + o}
                      for s, o in zip(srcs, offsets, strict=True) for x in s.manifest.get("sources", [])]
    man["rejected"] = [x for s in srcs for x in s.manifest.get("rejected", [])]
    refs = []
    for s, o in zip(srcs, offsets, strict=True):
        ref = provenance.dataset_ref(s.root, s.info, s.manifest)
        ref["episode_offset"] = o
        for k in ("provenance", "history"):
            if s.manifest.get(k):
                ref[k] = s.manifest[k]
        refs.append(ref)
    step = provenance.entry("merge", {"inputs": [str(p) for p in inputs], **({"overwrite": True} if overwrite
                                                                               else {})}, refs)
    man["provenance"] = [step]
    return man
