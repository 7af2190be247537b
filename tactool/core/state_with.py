"""Contact and force values appended to observation.state (`--state-with gate,rho,wrench,effort`): stock
lerobot policies (ACT, Diffusion, SmolVLA, pi0) read the state vector only, so this is how they see contact."""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np
import numpy.typing as npt

STATE_WITH = ("gate", "rho", "wrench", "effort")
CONTACT_NAMES = {"gate": "contact_gate", "rho": "contact_rho"}
SOURCE_KEY = {"gate": "observation.contact.gate", "rho": "observation.contact.rho",
              "wrench": "observation.wrench", "effort": "observation.effort"}


def parse_state_with(text: str | None) -> tuple[str, ...]:
    """'gate,rho' -> ('gate', 'rho') in the order given; ValueError naming what is allowed."""
    items = tuple(s.strip() for s in (text or "").split(",") if s.strip())
    bad = [s for s in items if s not in STATE_WITH]
    if bad:
        raise ValueError(f"--state-with {','.join(bad)}: not one of {', '.join(STATE_WITH)}")
    if len(set(items)) != len(items):
        raise ValueError(f"--state-with {text}: an item is named twice")
    return items


def appended_names(items: Sequence[str], names_of: Mapping[str, Sequence[str]]) -> list[str]:
    """The state names the items add; `names_of[key]` are the names of a stored feature (wrench, effort)."""
    out: list[str] = []
    for item in items:
        if item in CONTACT_NAMES:
            out.append(CONTACT_NAMES[item])
        else:
            out.extend(f"{item}_{n}" for n in names_of[SOURCE_KEY[item]])
    return out


def extended(state: npt.NDArray[np.float32], items: Sequence[str],
             values: Mapping[str, npt.NDArray[np.float32]]) -> npt.NDArray[np.float32]:
    """State rows (N, D) or one row (D,) with each item's values (same leading shape) appended, in order."""
    parts = [state]
    for item in items:
        v = np.asarray(values[SOURCE_KEY[item]], dtype=np.float32)
        parts.append(v.reshape(*state.shape[:-1], -1))
    return np.concatenate(parts, axis=-1).astype(np.float32)
