"""The one fold of per-part stats into a dataset's stats: lerobot's aggregate_stats([running, next]) part by
part, as lerobot's recorder folds episode by episode. Folding in that order (rather than aggregating all
parts at once, which differs in the last bits) is what makes --append, --resume, curation and `tactool gate`
give the stats of one uninterrupted run bit for bit."""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any


def fold(parts: Iterable[dict[str, Any]]) -> dict[str, Any] | None:
    """The stats of the parts taken together, or None for no part; a part without stats ({}) before the first
    one with stats is skipped, as the recorder starts from the first episode that has any."""
    from lerobot.datasets.compute_stats import aggregate_stats

    agg: dict[str, Any] | None = None
    for part in parts:
        agg = part if not agg else aggregate_stats([agg, part])
    return agg
