"""Shared test setup: offline hub, and the location of the optional real third-party data."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("HF_DATASETS_OFFLINE", "1")

SHARED = Path(os.environ.get("TACTOOL_SHARED", Path(__file__).resolve().parents[2] / "shared"))
REFDATA = SHARED / "refdata"


@pytest.fixture
def refdata() -> Path:
    if not REFDATA.is_dir():
        pytest.skip("../shared/refdata is not present")
    return REFDATA
