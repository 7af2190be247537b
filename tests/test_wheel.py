"""A non-editable install works as the checkout does: the wheel ships the JSON schemas and the message
definitions, reads its version from its own metadata, and `convert --mapping` and `validate` run from it."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def site(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The wheel built from a copy of the sources, installed into a folder of its own."""
    tmp = tmp_path_factory.mktemp("wheel")
    src = tmp / "src"
    src.mkdir()
    for name in ("pyproject.toml", "README.md"):
        shutil.copy2(ROOT / name, src / name)
    shutil.copytree(ROOT / "tactool", src / "tactool", ignore=shutil.ignore_patterns("__pycache__"))
    pip = [sys.executable, "-m", "pip", "--disable-pip-version-check", "-q"]
    subprocess.run([*pip, "wheel", "--no-deps", "--no-build-isolation", "-w", str(tmp / "dist"), str(src)],
                   check=True, cwd=tmp)
    wheel = next((tmp / "dist").glob("tactool-*.whl"))
    subprocess.run([*pip, "install", "--no-deps", "--no-compile", "--target", str(tmp / "site"), str(wheel)],
                   check=True, cwd=tmp)
    return tmp / "site"


def _tactool(site: Path, cwd: Path, *args: str) -> subprocess.CompletedProcess[str]:
    # Only the installed copy is importable as tactool: PYTHONPATH comes before the checkout's editable
    # install, and the working folder is not the checkout.
    env = {**os.environ, "PYTHONPATH": str(site), "HF_HUB_OFFLINE": "1"}
    return subprocess.run([sys.executable, "-m", "tactool", *args], cwd=cwd, env=env, capture_output=True,
                          text=True, timeout=600)


def test_wheel_ships_schemas_and_version(site: Path, tmp_path: Path) -> None:
    version = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["version"]
    code = ("import tactool, tactool.schemas as s; "
            "print(tactool.__file__); print(tactool.__version__); print(len([s.load(n) for n in s.NAMES]))")
    env = {**os.environ, "PYTHONPATH": str(site)}
    p = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, env=env, capture_output=True, text=True,
                       check=True)
    where, got, schemas = p.stdout.split()
    assert Path(where).is_relative_to(site) and got == version and int(schemas) == 6
    assert sorted(p.name for p in (site / "tactool" / "schemas").glob("*.json")) == [
        "dataset-stats.schema.json", "episode.schema.json", "gate-params.schema.json", "gate-stats.schema.json",
        "manifest.schema.json", "mapping.schema.json"]
    assert list((site / "tactool" / "decode" / "msgs").rglob("*.msg"))


def test_wheel_converts_with_a_mapping_and_validates(site: Path, tmp_path: Path) -> None:
    p = _tactool(site, tmp_path, "synth", "logs", "--num-episodes", "1", "--seconds", "1", "--scale", "0.15")
    assert p.returncode == 0, p.stderr
    log = next((tmp_path / "logs").iterdir())
    p = _tactool(site, tmp_path, "inspect", str(log), "--suggest-mapping", "rig.yaml")
    assert p.returncode == 0, p.stderr
    p = _tactool(site, tmp_path, "convert", str(log), "--out", "ds", "--mapping", "rig.yaml", "--json", "-q")
    assert p.returncode == 0, p.stderr
    assert json.loads(p.stdout)["episodes"] == 1
    p = _tactool(site, tmp_path, "validate", "ds", "--json", "--no-videos")
    assert p.returncode == 0, p.stdout + p.stderr
    report = json.loads(p.stdout)
    assert not [x for x in report["problems"] if x["level"] == "error"]
    assert not [s for s in report["skipped"] if "schema" in json.dumps(s).lower()], report["skipped"]
