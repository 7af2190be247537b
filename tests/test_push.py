"""`tactool push`: the dataset card, the files lerobot's push_to_hub uploads, the push itself up to the Hub's
HTTP API (huggingface_hub's HfApi calls are intercepted: nothing here reaches the Hub), and the one-line
errors of a Hub that cannot be reached or refuses the token, in a fresh process."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import threading
from collections.abc import Iterator
from http.server import BaseHTTPRequestHandler, HTTPServer
from pathlib import Path
from typing import Any

import pytest
from typer.testing import CliRunner

from tactool.cli import app
from tactool.interop.hub import HubError, PushOptions, card_description, make_plan, push, upload_files
from tactool.stats.gatestats import gate_params, gate_stats, load_episodes
from tests.helpers import digests

REPO = "u/n"


def _card_data(card: str) -> Any:
    from huggingface_hub import DatasetCard

    return DatasetCard(card).data


@pytest.fixture
def dataset(small_dataset: Path, tmp_path: Path) -> Path:
    """A copy of small_dataset with what push must leave out beside what it must upload."""
    root = tmp_path / "ds"
    shutil.copytree(small_dataset, root)
    (root / "images" / "observation.tactile.left").mkdir(parents=True)
    (root / "images" / "observation.tactile.left" / "frame_000000.png").write_bytes(b"png")
    (root / ".git").mkdir()
    (root / ".git" / "HEAD").write_text("ref: refs/heads/main\n")
    return root


def test_card_describes_the_dataset(small_dataset: Path) -> None:
    plan = make_plan(small_dataset, PushOptions(REPO, tags=("peeling", "tactile", "LeRobot")))
    card = plan.card
    data = _card_data(card)
    # lerobot's own header (its tag first, robotics, the parquet config) with tactool's tags, each once
    assert data.tags == ["LeRobot", "tactile", "visuo-tactile", "tactool", "peeling"]
    assert data.task_categories == ["robotics"] and data.license == "apache-2.0"
    assert data.configs[0]["data_files"] == "data/*/*.parquet"
    assert "This dataset was created using [LeRobot]" in card and "[meta/info.json](meta/info.json)" in card
    for key in ("observation.images.third_person", "observation.images.wrist", "observation.tactile.left",
                "observation.tactile.right"):
        assert f"| `{key}` |" in card
    assert "| `observation.tactile.left` | tactile | 175 x 100 x 3 | video (av1) | `/xense/left/rectify` |" in card
    assert "| franka | 30 | 4 | 469 |" in card  # robot type, fps, episodes, frames
    assert "sigmoid(clip(k * (rho_t - m) / (s + eps), -30, 30))" in card
    assert "| 0.002 | 0.001 | 4 | 1e-06 | 0.15 | 1 |" in card  # m s k eps g_min g_max of the manifest
    params, source = gate_params(small_dataset)
    gs = gate_stats(load_episodes(small_dataset), params, None, 0, source)
    assert f"| {gs['rho']['median']:.3e} | {gs['rho']['p90']:.3e} |" in card
    assert f"share of frames with g > 0.5: {gs['gate']['above_half']:.1%}" in card
    assert "share of frames in contact" in card
    assert "Codec error" in card and "Not measured" in card
    assert f'LeRobotDataset("{REPO}")' in card and f"lerobot-train --dataset.repo_id={REPO}" in card
    assert "meta/tactool/manifest.json" in card


def test_card_without_statistics_or_manifest(small_dataset: Path, tmp_path: Path) -> None:
    """Without data files the statistics cannot be computed; without a manifest no gate parameters are
    recorded: the card says so and still describes the streams from info.json."""
    root = tmp_path / "ds"
    shutil.copytree(small_dataset / "meta", root / "meta", ignore=shutil.ignore_patterns("tactool"))
    text = card_description(root, REPO)
    assert "Statistics were not computed (" in text and "no data/*.parquet files" in text
    assert "No gate parameters are recorded" in text
    assert "| `observation.tactile.right` | tactile | 175 x 100 x 3 | video (av1) | n/a | n/a |" in text


def test_card_shows_codec_error(small_dataset: Path, tmp_path: Path) -> None:
    report = {"reference": "source logs (manifest)", "frames": 465, "codec": {"codec": "av1", "pix_fmt": "yuv420p",
              "crf": 30}, "rho_raw": {"median": 1.7e-3}, "abs_error": {"median": 4.2e-4, "p90": 9e-4, "p99": 2e-3,
              "max": 3e-3}, "gate_moved_share": 0.125, "gate_move_threshold": 0.05}
    path = tmp_path / "codec.json"
    path.write_text(json.dumps(report))
    plan = make_plan(small_dataset, PushOptions(REPO, codec_error=path), render=False)
    text = plan.card_kwargs["dataset_description"]
    assert "| 1.700e-03 | 4.200e-04 | 9.000e-04 | 2.000e-03 | 3.000e-03 | 12.5% |" in text
    path.write_text("{}")
    with pytest.raises(Exception, match="not a report of"):
        make_plan(small_dataset, PushOptions(REPO, codec_error=path), render=False)


class Hub:
    """HfApi's calls that push_to_hub makes, recorded instead of sent: arguments, whether offline mode was
    lifted, and for upload_folder the files lying under folder_path at that moment."""

    def __init__(self, monkeypatch: pytest.MonkeyPatch) -> None:
        from huggingface_hub import HfApi, constants, repocard

        self.calls: list[tuple[str, dict[str, Any]]] = []
        self.offline_seen: list[bool] = []
        self.tree: list[str] = []
        self.card = ""
        self.upload_error: Exception | None = None
        hub = self

        def record(name: str) -> Any:
            def fake(_api: Any, *args: Any, **kwargs: Any) -> Any:
                hub.offline_seen.append(constants.HF_HUB_OFFLINE)
                hub.calls.append((name, {"args": args, **kwargs}))
                if name == "whoami":
                    return {"name": "u", "auth": {"accessToken": {"role": "write"}}}
                if name == "upload_folder":
                    base = Path(kwargs["folder_path"])
                    hub.tree = sorted(p.relative_to(base).as_posix() for p in base.rglob("*") if p.is_file())
                    if hub.upload_error is not None:
                        raise hub.upload_error
                return None
            return fake

        for name in ("whoami", "create_repo", "create_branch", "upload_folder", "upload_large_folder",
                     "delete_tag", "create_tag"):
            monkeypatch.setattr(HfApi, name, record(name))

        def upload_file(**kwargs: Any) -> None:  # RepoCard.push_to_hub's upload of README.md
            hub.offline_seen.append(constants.HF_HUB_OFFLINE)
            hub.card = Path(kwargs["path_or_fileobj"]).read_text(encoding="utf-8")
            hub.calls.append(("upload_file", kwargs))

        monkeypatch.setattr(repocard, "upload_file", upload_file)
        monkeypatch.setattr(repocard.RepoCard, "validate", lambda self, repo_type=None: None)
        monkeypatch.setenv("HF_TOKEN", "hf_fake")

    def call(self, name: str) -> dict[str, Any]:
        found = [kw for n, kw in self.calls if n == name]
        assert len(found) == 1, (name, self.calls)
        return found[0]


def test_push_through_lerobot(dataset: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from huggingface_hub import constants
    from huggingface_hub.utils import DEFAULT_IGNORE_PATTERNS, filter_repo_objects

    hub = Hub(monkeypatch)
    before = digests(dataset)
    opts = PushOptions(REPO, private=True, tags=("peeling",), branch="dev", license="cc-by-4.0")
    plan = make_plan(dataset, opts)
    summary = push(dataset, opts)

    assert constants.HF_HUB_OFFLINE and os.environ["HF_HUB_OFFLINE"] == "1"  # lifted for the push only
    assert hub.offline_seen and not any(hub.offline_seen)
    assert [n for n, _ in hub.calls] == ["whoami", "create_repo", "create_branch", "upload_folder",
                                         "upload_file", "delete_tag", "create_tag"]
    repo = hub.call("create_repo")
    assert repo["repo_id"] == REPO and repo["repo_type"] == "dataset" and repo["private"] is True
    assert hub.call("create_branch")["branch"] == "dev" and hub.call("create_branch")["revision"] is None
    up = hub.call("upload_folder")
    assert up["repo_id"] == REPO and up["repo_type"] == "dataset" and up["revision"] == "dev"
    assert Path(up["folder_path"]).resolve() == dataset.resolve()
    # the files upload_folder sends: its filter, with lerobot's patterns and its own defaults, on the folder
    sent = list(filter_repo_objects(hub.tree, allow_patterns=up["allow_patterns"],
                                    ignore_patterns=[*up["ignore_patterns"], *DEFAULT_IGNORE_PATTERNS]))
    assert sent == [f.path for f in plan.files] == [f.path for f in upload_files(dataset)]
    assert "meta/tactool/manifest.json" in sent and "meta/tactool/phases.parquet" in sent
    assert [p for p in sent if p.startswith("meta/tactool/episodes/")] == \
        [f"meta/tactool/episodes/episode_{i:06d}.json" for i in range(4)]
    assert not any(p.startswith(("images/", ".git/")) for p in sent)
    assert {f.path: f.bytes for f in plan.files}["meta/info.json"] == (dataset / "meta/info.json").stat().st_size

    card = hub.call("upload_file")
    assert card["path_in_repo"] == "README.md" and card["repo_type"] == "dataset" and card["revision"] == "dev"
    assert hub.card == plan.card  # what --dry-run shows is what lerobot uploads
    assert _card_data(hub.card).tags == ["LeRobot", "tactile", "visuo-tactile", "tactool", "peeling"]
    assert _card_data(hub.card).license == "cc-by-4.0"
    assert "### Contact gate (Dream-Tac)" in hub.card
    tag = hub.call("create_tag")
    assert tag["tag"] == "v3.0" and tag["revision"] == "dev" and tag["repo_type"] == "dataset"

    assert digests(dataset) == before  # info.json and everything else left as they were
    assert summary["repo_id"] == REPO and summary["files"] == len(plan.files) and summary["user"] == "u"


def test_push_defaults_and_an_upload_refused(dataset: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import httpx
    from huggingface_hub import constants
    from huggingface_hub.errors import HfHubHTTPError

    hub = Hub(monkeypatch)
    push(dataset, PushOptions(REPO))
    assert hub.call("create_repo")["private"] is None  # the Hub's (or the organisation's) default
    assert hub.call("upload_folder")["revision"] is None and "create_branch" not in [n for n, _ in hub.calls]
    assert _card_data(hub.card).license == "apache-2.0"

    hub.calls.clear()
    resp = httpx.Response(403, request=httpx.Request("POST", "https://huggingface.co/api/datasets/u/n/commit/main"))
    hub.upload_error = HfHubHTTPError("403 Forbidden: you may not write here", response=resp)
    with pytest.raises(HubError) as err:
        push(dataset, PushOptions(REPO))
    msg = str(err.value)
    assert "\n" not in msg and REPO in msg and "403" in msg and "hf auth login" in msg and "HF_TOKEN" in msg
    assert "did not finish" in msg
    assert constants.HF_HUB_OFFLINE  # offline again after a failure


def test_dry_run_json_offline(small_dataset: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """--dry-run --json with offline mode on (any request would fail) and no token."""
    monkeypatch.delenv("HF_TOKEN", raising=False)
    res = CliRunner().invoke(app, ["push", str(small_dataset), "--repo-id", REPO, "--tags", "a,b", "--dry-run",
                                   "--json"])
    assert res.exit_code == 0, res.output
    doc = json.loads(res.stdout)
    assert doc["dry_run"] is True and doc["repo_id"] == REPO
    assert [f["path"] for f in doc["files"]] == [f.path for f in upload_files(small_dataset)]
    assert doc["bytes"] == sum(f["bytes"] for f in doc["files"]) > 0
    assert doc["tags"] == ["LeRobot", "tactile", "visuo-tactile", "tactool", "a", "b"]
    assert doc["card"].startswith("---\n") and "observation.tactile.left" in doc["card"]

    res = CliRunner().invoke(app, ["push", str(small_dataset), "--repo-id", "no-namespace", "--dry-run"])
    assert res.exit_code == 2 and "USER/NAME" in res.output


def _push_cli(dataset: Path, env: dict[str, str]) -> subprocess.CompletedProcess[str]:
    """`python -m tactool push DATASET --repo-id u/n` in a fresh process, offline mode set as tactool's other
    commands have it (push lifts it for itself)."""
    base = {k: v for k, v in os.environ.items() if k not in ("HF_TOKEN", "HF_ENDPOINT")}
    return subprocess.run([sys.executable, "-m", "tactool", "push", str(dataset), "--repo-id", REPO],
                          capture_output=True, text=True, check=False, timeout=120,
                          env={**base, "HF_HUB_OFFLINE": "1", **env})


def _one_line(p: subprocess.CompletedProcess[str]) -> str:
    assert p.returncode != 0
    assert "Traceback" not in p.stderr + p.stdout
    lines = [ln for ln in p.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1, p.stderr
    assert REPO in lines[0]
    return lines[0]


def test_unreachable_hub(small_dataset: Path, tmp_path: Path) -> None:
    """Port 9 refuses at once: a network failure, reported in one line, nothing uploaded."""
    line = _one_line(_push_cli(small_dataset, {"HF_ENDPOINT": "http://127.0.0.1:9", "HF_TOKEN": "hf_fake",
                                               "HF_HOME": str(tmp_path / "hf")}))
    assert "cannot reach the Hugging Face Hub" in line and "127.0.0.1:9" in line and "nothing was uploaded" in line


def test_no_token(small_dataset: Path, tmp_path: Path) -> None:
    line = _one_line(_push_cli(small_dataset, {"HF_ENDPOINT": "http://127.0.0.1:9", "HF_HOME": str(tmp_path / "hf")}))
    assert "no Hugging Face token" in line and "hf auth login" in line and "HF_TOKEN" in line


@pytest.fixture
def fake_hub() -> Iterator[tuple[str, dict[str, Any]]]:
    """A local HTTP server that answers every GET (push's first is /api/whoami-v2) as told: status, body."""
    answer: dict[str, Any] = {"status": 500, "body": {}}

    class Handler(BaseHTTPRequestHandler):
        def do_GET(self) -> None:
            body = json.dumps(answer["body"]).encode()
            self.send_response(answer["status"])
            self.send_header("Content-Type", "application/json")
            self.send_header("Content-Length", str(len(body)))
            self.end_headers()
            self.wfile.write(body)

        def log_message(self, *args: Any) -> None:
            pass

    server = HTTPServer(("127.0.0.1", 0), Handler)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    try:
        yield f"http://127.0.0.1:{server.server_address[1]}", answer
    finally:
        server.shutdown()
        server.server_close()


@pytest.mark.parametrize(("status", "body", "says"), [
    (401, {"error": "Invalid credentials in Authorization header"}, "rejected the token (401"),
    (200, {"name": "u", "auth": {"accessToken": {"role": "read"}}}, "the token is read-only"),
])
def test_token_refused(small_dataset: Path, tmp_path: Path, fake_hub: tuple[str, dict[str, Any]], status: int,
                       body: dict[str, Any], says: str) -> None:
    url, answer = fake_hub
    answer.update(status=status, body=body)
    line = _one_line(_push_cli(small_dataset, {"HF_ENDPOINT": url, "HF_TOKEN": "hf_fake",
                                               "HF_HOME": str(tmp_path / "hf")}))
    assert says in line and "hf auth login" in line and "HF_TOKEN" in line and "nothing was uploaded" in line
