"""tactool's JSON Schemas (mapping file, manifest, per-episode records, gate parameter files, the stats
documents), shipped inside the package and read with importlib.resources, so a wheel has them too."""

from __future__ import annotations

import json
from functools import cache
from importlib.resources import files
from typing import Any

NAMES = ("dataset-stats", "episode", "gate-params", "gate-stats", "manifest", "mapping")


@cache
def load(name: str) -> dict[str, Any]:
    """The schema `name` ("mapping" or "mapping.schema.json")."""
    stem = name.removesuffix(".schema.json")
    if stem not in NAMES:
        raise KeyError(f"no schema {name!r} (schemas: {', '.join(NAMES)})")
    doc: dict[str, Any] = json.loads(files(__package__).joinpath(f"{stem}.schema.json").read_text("utf-8"))
    return doc
