"""`tactool curate split`: train / val (/ test) by episode, stratified by task, seeded; written into
info.json's "splits".

lerobot writes splits as "start:stop" and reads them nowhere itself (0.6); a stratified split is rarely one
range, so a split is written as comma-joined ranges ("0:3,5:9"), which tactool.model.data.split_episodes
reads. Episodes are not reordered: an index keeps meaning the same episode.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from tactool.curate import provenance, rebuild
from tactool.curate.source import load
from tactool.dataset.layout import encode_split
from tactool.errors import DatasetError


@dataclass
class SplitResult:
    source: Path
    splits: dict[str, list[int]]  # split -> episode indices
    tasks: dict[int, str]
    written: rebuild.Result | None


def assign(tasks: list[str], fractions: dict[str, float], seed: int) -> dict[str, list[int]]:
    """Episodes (given by their tasks) -> {"train": [...], name: [...]} for each named fraction.

    Each split gets round(fraction * N) episodes, at least one where that leaves one for train; they are
    spread over the tasks in proportion to each task's episodes (largest remainders, ties broken by the seed),
    and drawn at random within a task."""
    n = len(tasks)
    for name, f in fractions.items():
        if not 0 <= f < 1:
            raise DatasetError(f"--{name} {f:g} must be in [0, 1)")
    if sum(fractions.values()) >= 1:
        raise DatasetError(f"the split fractions sum to {sum(fractions.values()):g}: nothing left for train")
    rng = np.random.default_rng(seed)
    names = [k for k, f in fractions.items() if f > 0]
    target = {k: round(fractions[k] * n) for k in names}
    for k in names:
        if target[k] == 0 and n - sum(target.values()) > 1:
            target[k] = 1
    while sum(target.values()) > n - 1 and any(v > 0 for v in target.values()):
        k = max(target, key=lambda x: target[x])
        target[k] -= 1
    groups: dict[str, list[int]] = {}
    for e, t in enumerate(tasks):
        groups.setdefault(t, []).append(e)
    order = sorted(groups)
    shuffled = {t: [groups[t][i] for i in rng.permutation(len(groups[t]))] for t in order}
    left = {t: len(groups[t]) for t in order}
    out: dict[str, list[int]] = {}
    taken = {t: 0 for t in order}
    for k in names:
        quota = {t: fractions[k] * len(groups[t]) for t in order}
        count = {t: min(math.floor(quota[t]), left[t]) for t in order}
        tie = dict(zip(order, rng.random(len(order)), strict=True))
        rank = sorted(order, key=lambda t: (-(quota[t] - math.floor(quota[t])), -left[t], tie[t]))
        need = target[k] - sum(count.values())
        while need > 0 and any(left[t] > count[t] for t in order):
            for t in rank:
                if need > 0 and left[t] > count[t]:
                    count[t] += 1
                    need -= 1
        while need < 0:
            t = max(order, key=lambda x: (count[x], tie[x]))
            count[t] -= 1
            need += 1
        out[k] = sorted(e for t in order for e in shuffled[t][taken[t]:taken[t] + count[t]])
        for t in order:
            taken[t] += count[t]
            left[t] -= count[t]
    out = {"train": sorted(e for t in order for e in shuffled[t][taken[t]:]), **out}
    return out


def split_dataset(root: Path, out: Path | None, *, val: float = 0.1, test: float = 0.0, seed: int = 0,
                  dry_run: bool = False, in_place: bool = False, overwrite: bool = False) -> SplitResult:
    src = load(root)
    tasks = {e: src.task(e) for e in range(src.n)}
    splits = assign([tasks[e] for e in range(src.n)], {"val": val, "test": test}, seed)
    if dry_run:
        return SplitResult(src.root, splits, tasks, None)
    step = provenance.entry("split", {"val": val, "test": test, "seed": seed},
                            [provenance.dataset_ref(src.root, src.info, src.manifest)],
                            {"splits": {k: encode_split(v) for k, v in splits.items() if v}})
    res = rebuild.relabel(src, out, step, splits=splits, in_place=in_place, overwrite=overwrite)
    return SplitResult(src.root, splits, tasks, res)
