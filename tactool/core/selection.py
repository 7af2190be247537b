"""The one syntax for choosing episodes, shared by every command: `--episodes 0,3,5-9`.

A comma-separated list of indices and ranges: `5-9` is 5 to 9 inclusive; `2:5` (Python's slice, 5 not
included) is accepted too, as curate has always taken it. The result is sorted and unique."""

from __future__ import annotations

SYNTAX = "0,3,5-9 (5-9: 5 to 9 inclusive; 2:5 is 2, 3, 4)"


def parse_episodes(text: str) -> list[int]:
    """'0,3,5-9' -> [0, 3, 5, 6, 7, 8, 9]; ValueError naming the part that is not an index or a range."""
    out: set[int] = set()
    for part in (p.strip() for p in text.split(",")):
        if not part:
            continue
        sep = ":" if ":" in part else "-" if "-" in part.lstrip("-") else ""
        try:
            if sep:
                a, b = (int(x) for x in part.split(sep, 1))
                span = range(a, b + 1 if sep == "-" else b)
            else:
                span = range(int(part), int(part) + 1)
        except ValueError as err:
            raise ValueError(f"{part!r} is not an episode index or range (expected e.g. {SYNTAX})") from err
        if len(span) == 0:
            raise ValueError(f"the range {part!r} is empty")
        if span.start < 0:
            raise ValueError(f"{part!r}: episode indices start at 0")
        out.update(span)
    if not out:
        raise ValueError(f"{text!r} names no episode (expected e.g. {SYNTAX})")
    return sorted(out)
