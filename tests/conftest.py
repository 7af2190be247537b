"""Shared test setup: offline hub, the optional real third-party data, the shared synthetic datasets."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from tests.helpers import REFDATA

os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("HF_DATASETS_OFFLINE", "1")


@pytest.fixture
def refdata() -> Path:
    if not REFDATA.is_dir():
        pytest.skip("../shared/refdata is not present")
    return REFDATA


SMALL = {"format": "mcap", "episodes": 4, "seconds": 4.0, "task": "mixed", "scale": 0.25, "seed": 5}


@pytest.fixture(scope="session", autouse=True)
def _latent_cache(tmp_path_factory: pytest.TempPathFactory) -> None:
    """Latent caches of the tests (and of the tactool commands they start) stay out of the home folder."""
    os.environ["TACTOOL_CACHE"] = str(tmp_path_factory.mktemp("tactool-cache"))


@pytest.fixture(scope="session")
def small_logs(tmp_path_factory: pytest.TempPathFactory) -> list[Path]:
    """4 synthetic mcap logs of 4 s at scale 0.25: peel-cucumber, cut-banana, insert-usb, play-mahjong."""
    from tactool.synth import SynthConfig, write_logs

    return write_logs(tmp_path_factory.mktemp("small_logs") / "logs", SynthConfig(**SMALL))  # type: ignore[arg-type]


@pytest.fixture(scope="session")
def small_dataset(tmp_path_factory: pytest.TempPathFactory, small_logs: list[Path]) -> Path:
    """small_logs converted with the defaults (AV1 video). Shared: copy it before changing it."""
    from tactool.convert import ConvertOptions, convert

    res = convert(small_logs, tmp_path_factory.mktemp("small_dataset") / "ds", ConvertOptions())
    assert res.rejected == [] and res.out is not None
    return res.out


@pytest.fixture(scope="session")
def lossless_dataset(tmp_path_factory: pytest.TempPathFactory, small_logs: list[Path]) -> Path:
    """small_logs converted with the tactile views stored losslessly (PNG). Shared: copy it before changing it."""
    from tactool.convert import ConvertOptions, convert
    from tactool.dataset.writer import WriterOptions

    res = convert(small_logs, tmp_path_factory.mktemp("lossless_dataset") / "ds",
                  ConvertOptions(writer=WriterOptions(tactile_storage="image")))
    assert res.rejected == [] and res.out is not None
    return res.out


# Hypothesis profiles for tests/test_fuzz.py: "ci" (default) is quick and the same every run; "nightly"
# (HYPOTHESIS_PROFILE=nightly, `make fuzz`) explores fresh inputs, over 10,000 generated messages in all.
# No example database: it would be a .hypothesis folder in the checkout; failures print their reproducer.
from hypothesis import HealthCheck, settings  # noqa: E402

_SLOW_OK = [HealthCheck.too_slow, HealthCheck.data_too_large]  # image-sized examples are slow and big by design
settings.register_profile("ci", max_examples=200, derandomize=True, deadline=None, database=None,
                          suppress_health_check=_SLOW_OK)
settings.register_profile("nightly", max_examples=1000, deadline=None, database=None, print_blob=True,
                          suppress_health_check=_SLOW_OK)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))
