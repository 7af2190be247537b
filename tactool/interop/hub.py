"""`tactool push`: a local dataset to the Hugging Face Hub through lerobot's own `LeRobotDataset.push_to_hub`,
with a dataset card in lerobot's format whose description tactool writes from the dataset's metadata and
statistics.

The one place in tactool that asks for a network. Everything else runs offline (the CLI sets
HF_HUB_OFFLINE=1); push turns offline mode off only around its own Hub calls (`hub_mode`), and opens the
dataset with it on, so a damaged local dataset is an error rather than a download into DATASET.
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Final

from tactool.core.gate import GateParams
from tactool.core.roles import camera_keys, recognised, role_of_key
from tactool.dataset import layout, meta
from tactool.dataset.location import check_repo_id
from tactool.errors import DatasetError, TactoolError, one_line

# What LeRobotDataset.push_to_hub leaves out of the upload with push_videos=True (lerobot 0.6.1): lerobot's
# temporary PNG folder. Everything else under the root goes, meta/tactool/ included; tests/test_push.py
# checks this against the patterns lerobot really passes to upload_folder.
LEROBOT_IGNORE: Final[tuple[str, ...]] = ("images/",)
CARD_FILE: Final = "README.md"
BASE_TAGS: Final[tuple[str, ...]] = ("tactile", "visuo-tactile", "tactool")
LEROBOT_TAG: Final = "LeRobot"  # lerobot's create_lerobot_dataset_card always puts it first
DEFAULT_LICENSE: Final = "apache-2.0"  # push_to_hub's own default
PAPER: Final = "Dream-Tac: A Unified Tactile World Action Model for Contact-Rich Robot Manipulation"
LOGIN_HINT: Final = "log in with `hf auth login` or set HF_TOKEN to a token with write access"


class HubError(TactoolError):
    """The Hub cannot be reached, or refused the token or the upload."""


@dataclass(frozen=True)
class PushOptions:
    repo_id: str  # USER/NAME or ORG/NAME
    private: bool = False
    tags: tuple[str, ...] = ()  # besides BASE_TAGS and lerobot's own
    branch: str | None = None
    license: str = DEFAULT_LICENSE
    codec_error: Path | None = None  # the JSON of `tactool gate codec-error DATASET --json`


@dataclass(frozen=True)
class UploadFile:
    path: str  # relative to the dataset root, as in the repository
    bytes: int


@dataclass
class PushPlan:
    """What a push sends: the folder's files (the card is uploaded after them, as README.md) and the card."""

    dataset: Path
    repo_id: str
    branch: str | None
    private: bool
    license: str
    tags: list[str]  # given to push_to_hub; lerobot puts LEROBOT_TAG before them
    card_kwargs: dict[str, str]  # given to push_to_hub, which passes them to create_lerobot_dataset_card
    files: list[UploadFile] = field(default_factory=list)
    card: str = ""

    def to_dict(self) -> dict[str, Any]:
        return {"dataset": str(self.dataset), "repo_id": self.repo_id, "branch": self.branch,
                "private": self.private, "license": self.license, "tags": [LEROBOT_TAG, *self.tags],
                "files": [asdict(f) for f in self.files], "bytes": sum(f.bytes for f in self.files),
                "card_file": CARD_FILE, "card": self.card}


def card_tags(extra: tuple[str, ...] | list[str]) -> list[str]:
    """BASE_TAGS and `extra`, each once, in order; lerobot adds its own LEROBOT_TAG in front."""
    out: list[str] = []
    for t in (*BASE_TAGS, *extra):
        t = t.strip()
        if t and t != LEROBOT_TAG and t not in out:
            out.append(t)
    return out


def upload_files(root: Path) -> list[UploadFile]:
    """The files push_to_hub uploads from `root`: upload_folder's filter with lerobot's ignore patterns and
    huggingface_hub's default ones (.git, .cache/huggingface), applied to the same relative paths."""
    from huggingface_hub.utils import DEFAULT_IGNORE_PATTERNS, filter_repo_objects

    base = root.expanduser().resolve()
    rel = {p.relative_to(base).as_posix(): p for p in sorted(base.glob("**/*")) if p.is_file()}
    kept = filter_repo_objects(list(rel), ignore_patterns=[*LEROBOT_IGNORE, *DEFAULT_IGNORE_PATTERNS])
    return [UploadFile(r, rel[r].stat().st_size) for r in kept]


@contextmanager
def hub_mode(offline: bool) -> Iterator[None]:
    """Offline mode on or off for the block. huggingface_hub copies HF_HUB_OFFLINE into
    constants.HF_HUB_OFFLINE when it is imported and checks that copy on every request, so both change."""
    from huggingface_hub import constants

    old_env, old_const = os.environ.get("HF_HUB_OFFLINE"), constants.HF_HUB_OFFLINE
    os.environ["HF_HUB_OFFLINE"] = "1" if offline else "0"
    constants.HF_HUB_OFFLINE = offline
    try:
        yield
    finally:
        constants.HF_HUB_OFFLINE = old_const
        if old_env is None:
            os.environ.pop("HF_HUB_OFFLINE", None)
        else:
            os.environ["HF_HUB_OFFLINE"] = old_env


def hub_error(repo_id: str, err: Exception, uploading: bool) -> HubError:
    """One line for a failed Hub call: what happened to `repo_id` and what to do."""
    from huggingface_hub import constants
    from huggingface_hub.errors import HfHubHTTPError

    after = ("; the upload did not finish: run the same command again"
             if uploading else "; nothing was uploaded")
    if isinstance(err, HfHubHTTPError):
        status = err.response.status_code if err.response is not None else None
        said = one_line(str(err), 200)
        if status == 401:
            return HubError(f"push {repo_id}: the Hub rejected the token (401: {said}); {LOGIN_HINT}{after}")
        if status == 403:
            return HubError(f"push {repo_id}: the token may not write to {repo_id} (403: {said}); {LOGIN_HINT} "
                            f"to {repo_id.split('/')[0]}{after}")
        return HubError(f"push {repo_id}: the Hub answered {status or 'an error'}: {said}{after}")
    import httpx

    if not isinstance(err, httpx.TransportError | ConnectionError | TimeoutError):  # a file, or the card
        return HubError(f"push {repo_id}: {one_line(str(err), 300) or type(err).__name__}{after}")
    return HubError(f"push {repo_id}: cannot reach the Hugging Face Hub at {constants.ENDPOINT} "
                    f"({one_line(str(err), 160) or type(err).__name__}); check the network or HF_ENDPOINT and try "
                    f"again{after}")


def _hub_failures() -> tuple[type[Exception], ...]:
    """What a Hub call raises for the network, an HTTP status, a file or a rejected card: HfHubHTTPError (an
    httpx HTTPError and an OSError), httpx's transport errors, OSError, ValueError (the card's validation)."""
    import httpx

    return (httpx.HTTPError, OSError, ValueError)


def check_access(repo_id: str) -> str:
    """The token's user name, asked of the Hub before any work: a missing or rejected token, a read-only one
    or an unreachable Hub fails here, in seconds, with nothing uploaded."""
    from huggingface_hub import HfApi, get_token

    if get_token() is None:
        raise HubError(f"push {repo_id}: no Hugging Face token; {LOGIN_HINT}; nothing was uploaded")
    with hub_mode(offline=False):
        try:
            who = HfApi().whoami()
        except _hub_failures() as err:
            raise hub_error(repo_id, err, uploading=False) from err
    role = ((who.get("auth") or {}).get("accessToken") or {}).get("role")
    if role == "read":
        raise HubError(f"push {repo_id}: the token is read-only; {LOGIN_HINT}; nothing was uploaded")
    return str(who.get("name", ""))


# --- the card -------------------------------------------------------------------------------------------

def _fmt(x: Any, spec: str = ".3g") -> str:
    return "n/a" if x is None or (isinstance(x, float) and x != x) else format(x, spec)


def _shape(spec: dict[str, Any]) -> str:
    return " x ".join(str(n) for n in spec.get("shape") or []) or "?"


def _stream_rates(records: list[dict[str, Any]]) -> dict[str, tuple[str | None, float | None]]:
    """role -> (topic, messages per second of episode) over every episode record."""
    msgs: dict[str, int] = {}
    secs: dict[str, float] = {}
    topic: dict[str, str | None] = {}
    for rec in records:
        for role, q in (rec.get("streams") or {}).items():
            msgs[role] = msgs.get(role, 0) + int(q.get("messages", 0))
            secs[role] = secs.get(role, 0.0) + float(rec.get("duration_s") or 0.0)
            topic.setdefault(role, q.get("topic"))
    return {r: (topic[r], msgs[r] / secs[r] if secs[r] > 0 else None) for r in msgs}


def _statistics(root: Path) -> tuple[dict[str, Any] | None, dict[str, Any] | None, str | None]:
    """(dataset_stats, gate_stats, why they are missing): what `tactool stats` writes to dataset_stats.json
    and gate_stats.json, computed here from the parquet columns alone (no frame is decoded)."""
    from tactool.stats.datasetstats import dataset_stats
    from tactool.stats.gatestats import gate_params, gate_stats, load_episodes

    try:
        ds = dataset_stats(root)
        if not ds["tactile"]["available"]:
            return ds, None, "the dataset has no contact gate columns"
        params, source = gate_params(root)
        return ds, gate_stats(load_episodes(root), params, None, 0, source), None
    except (DatasetError, ValueError, KeyError) as err:
        return None, None, one_line(str(err), 200)


def read_codec_error(path: Path) -> dict[str, Any]:
    """A report of `tactool gate codec-error --json`, checked to be one."""
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as err:
        raise DatasetError(f"{path}: cannot read it: {err}") from err
    if not isinstance(doc, dict) or not {"abs_error", "gate_moved_share", "rho_raw"} <= set(doc):
        raise DatasetError(f"{path}: not a report of `tactool gate codec-error --json`")
    return doc


def _streams_section(inf: dict[str, Any], records: list[dict[str, Any]]) -> list[str]:
    feats: dict[str, Any] = inf["features"]
    rates = _stream_rates(records)
    tactile = recognised(feats)
    out = ["### Cameras and tactile sensors", "",
           "| feature | kind | shape (H x W x C) | storage | topic | rate |", "|---|---|---|---|---|---|"]
    for key in [*camera_keys(k for k in feats if k not in tactile), *tactile]:
        spec = feats[key]
        vinfo = spec.get("info") or {}
        storage = f"video ({vinfo.get('video.codec', '?')})" if spec.get("dtype") == "video" \
            else str(spec.get("dtype"))
        topic, rate = rates.get(role_of_key(key), (None, None))
        out.append(f"| `{key}` | {'tactile' if key in tactile else 'camera'} | {_shape(spec)} | {storage} | "
                   f"{f'`{topic}`' if topic else 'n/a'} | {f'{rate:.1f} Hz' if rate else 'n/a'} |")
    out += ["", f"Every stream is resampled onto the dataset's {inf.get('fps')} Hz grid; a rate is the source "
            "messages per second of episode, from tactool's per-episode records.", ""]
    other = [(k, v) for k, v in feats.items() if k not in tactile and v.get("dtype") not in ("video", "image")
             and k not in layout.INDEX_COLUMNS]
    if other:
        out += ["### Other features", "", "| feature | dtype | shape | names |", "|---|---|---|---|"]
        for k, v in other:
            names = v.get("names")
            named = ", ".join(str(n) for n in names) if isinstance(names, list) else ""
            out.append(f"| `{k}` | {v.get('dtype')} | {_shape(v)} | {named} |")
        out.append("")
    return out


def _gate_section(man: dict[str, Any] | None, params: GateParams | None) -> list[str]:
    out = ["### Contact gate (Dream-Tac)", ""]
    if params is None:
        return [*out, "No gate parameters are recorded (the dataset has no tactool manifest).", ""]
    sec = meta.gate_section(man)
    p = params
    out += ["Per frame, `observation.contact.delta` holds each tactile view's mean absolute frame difference "
            "(over pixels and channels, / 255), `observation.contact.rho` their maximum rho_t (rho_0 = 0) and "
            "`observation.contact.gate` the gate:", "",
            "```",
            "g_t = g_min + (g_max - g_min) * sigmoid(clip(k * (rho_t - m) / (s + eps), -30, 30))",
            "```", "",
            "| m | s | k | eps | g_min | g_max |", "|---|---|---|---|---|---|",
            f"| {p.m:g} | {p.s:g} | {p.k:g} | {p.eps:g} | {p.g_min:g} | {p.g_max:g} |", "",
            f"rho was computed from {sec.get('computed_from', 'the tactile frames')} "
            f"(resolution: {sec.get('resolution', 'n/a')})."]
    if isinstance(sec.get("calibration"), dict):
        method = sec["calibration"].get("method", "tactool gate calibrate")
        out.append(f"m and s were calibrated on this data ({method}).")
    if isinstance(sec.get("repeats"), dict) and sec["repeats"].get("text"):
        out.append(f"Repeated tactile frames: {sec['repeats']['text']}")
    return [*out, ""]


def _stats_section(ds: dict[str, Any] | None, gs: dict[str, Any] | None, why: str | None) -> list[str]:
    out = ["### Gate statistics", ""]
    if gs is None:
        return [*out, f"Statistics were not computed ({why}).", ""]
    r, g = gs["rho"], gs["gate"]
    out += [f"Over timesteps t >= 1 of {len(gs['sample']['episodes'])} episodes ({r['count']} steps), as "
            "`tactool stats` computes them:", "",
            "| rho median | rho p90 | rho mean | rho std | rho CV |", "|---|---|---|---|---|",
            f"| {_fmt(r['median'], '.3e')} | {_fmt(r['p90'], '.3e')} | {_fmt(r['mean'], '.3e')} | "
            f"{_fmt(r['std'], '.3e')} | {_fmt(r['cv'], '.2f')} |", "",
            f"- gate span (share of [g_min, g_max], mean over episodes): {_fmt(g['span_mean'], '.2f')}",
            f"- gate time average per episode: {_fmt(g['time_mean_min'], '.2f')} to {_fmt(g['time_mean_max'], '.2f')}",
            f"- share of frames with g > 0.5: {_fmt(g['above_half'], '.1%')}"]
    tac = (ds or {}).get("tactile") or {}
    cf = tac.get("contact_fraction")
    if cf:
        out.append(f"- share of frames in contact (contact phase, {tac.get('phases_origin')} phases): mean "
                   f"{_fmt(cf['mean'], '.1%')} per episode ({_fmt(cf['min'], '.1%')} to {_fmt(cf['max'], '.1%')}); "
                   f"{tac.get('onsets_total')} contact onsets, {tac.get('episodes_without_contact')} episodes "
                   "without contact")
    return [*out, ""]


def _codec_section(man: dict[str, Any] | None, report: dict[str, Any] | None) -> list[str]:
    out = ["### Codec error", ""]
    if report is not None:
        e, raw = report["abs_error"], report["rho_raw"]
        codec = report.get("codec") or {}
        out += [f"rho from the stored (decoded) tactile frames against rho from the raw frames "
                f"({report.get('reference', 'source logs')}; {report.get('frames', 'n/a')} frames"
                + (f"; {codec.get('codec')} {codec.get('pix_fmt')}, crf {codec.get('crf')}" if codec else "") + "):",
                "", "| rho raw median | abs error median | p90 | p99 | max | gate moved share |",
                "|---|---|---|---|---|---|",
                f"| {_fmt(raw.get('median'), '.3e')} | {_fmt(e.get('median'), '.3e')} | {_fmt(e.get('p90'), '.3e')} | "
                f"{_fmt(e.get('p99'), '.3e')} | {_fmt(e.get('max'), '.3e')} | "
                f"{_fmt(report.get('gate_moved_share'), '.1%')} |", "",
                f"(gate moved: |g_decoded - g_raw| > {report.get('gate_move_threshold', 0.05)})", ""]
        return out
    if (man or {}).get("tactile_storage") == "image":
        return [*out, "Tactile frames are stored losslessly (images): rho recomputed from them is exact.", ""]
    return [*out, "Not measured. The gate columns were computed from the raw frames at ingest; rho recomputed "
            "from the stored video differs by the codec's noise (`tactool gate codec-error DATASET` measures "
            "it).", ""]


def card_description(root: Path, repo_id: str, codec_error: dict[str, Any] | None = None) -> str:
    """The markdown that goes into lerobot's card template as its dataset_description."""
    inf = meta.info(root)
    man = meta.manifest(root)
    records = meta.episode_records(root)
    fps = inf.get("fps")
    frames = int(inf.get("total_frames") or 0)
    tasks = meta.tasks(root)
    made = f"tactool {man.get('tactool_version', '')}".strip() if man else "LeRobot"
    lines = [f"**{repo_id.split('/')[-1]}**: a visuo-tactile robot manipulation dataset in LeRobot "
             f"{inf.get('codebase_version', 'v3.0')} format, written by {made}.", "",
             "| robot type | fps | episodes | frames | duration | tasks |", "|---|---|---|---|---|---|",
             f"| {inf.get('robot_type') or 'n/a'} | {fps} | {inf.get('total_episodes')} | {frames} | "
             f"{frames / float(fps or 30):.1f} s | {len(tasks)} |", ""]
    if tasks:
        lines += ["Tasks: " + "; ".join(f"\"{t}\"" for t in tasks[:12]) + (" ..." if len(tasks) > 12 else ""), ""]
    lines += _streams_section(inf, records)
    lines += _gate_section(man, meta.gate_params(man, root))
    lines += _stats_section(*_statistics(root))
    lines += _codec_section(man, codec_error)
    lines += ["### Use", "", "```python", "from lerobot.datasets.lerobot_dataset import LeRobotDataset", "",
              f'ds = LeRobotDataset("{repo_id}")',
              'frame = ds[0]  # includes observation.contact.rho and observation.contact.gate', "```", "",
              "```bash",
              f"lerobot-train --dataset.repo_id={repo_id} --policy.type=act --policy.push_to_hub=false "
              f"--output_dir=outputs/train/{repo_id.split('/')[-1]}", "```", ""]
    if man is not None:
        lines += ["### tactool metadata", "",
                  f"`{layout.MANIFEST}` records the tactool version, the gate parameters, the source logs (size, "
                  f"sha256), the topic mapping and the sync settings; `{layout.EPISODE_META_DIR}/` holds one record "
                  "per episode (source, success label, operator, sync quality, dropped and duplicated frames)"
                  + (f"; `{layout.PHASES}` the contact phases" if (root / layout.PHASES).is_file() else "")
                  + ". LeRobot ignores these files; tactool reads them.", ""]
    return "\n".join(lines)


def make_plan(root: Path, opts: PushOptions, *, render: bool = True) -> PushPlan:
    """Everything a push sends, without any network: the files, the card's arguments and (`render`) the card
    as lerobot renders it, with the same call and arguments that push_to_hub makes."""
    check_repo_id(opts.repo_id)
    if not meta.is_dataset(root):
        raise DatasetError(f"{root}: not a LeRobot dataset (no {layout.INFO})")
    report = read_codec_error(opts.codec_error) if opts.codec_error is not None else None
    plan = PushPlan(root, opts.repo_id, opts.branch, opts.private, opts.license, card_tags(opts.tags),
                    {"dataset_description": card_description(root, opts.repo_id, report), "paper": PAPER})
    plan.files = upload_files(root)
    if render:
        from lerobot.datasets.utils import create_lerobot_dataset_card

        info = open_metadata(root, opts.repo_id).info
        plan.card = str(create_lerobot_dataset_card(tags=plan.tags, dataset_info=info, license=plan.license,
                                                    repo_id=plan.repo_id, **plan.card_kwargs))
    return plan


def open_metadata(root: Path, repo_id: str) -> Any:
    from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata

    with hub_mode(offline=True):
        try:
            return LeRobotDatasetMetadata(repo_id, root=root)
        except Exception as err:  # lerobot raises many types for a dataset it cannot read
            raise DatasetError(f"{root}: lerobot cannot open it: {one_line(str(err), 300)}") from err


def open_dataset(root: Path, repo_id: str) -> Any:
    """LeRobotDataset of `root` under the Hub name `repo_id`, opened offline; nothing on disk changes."""
    from tactool.dataset.lerobot_compat import video_backend

    backend = video_backend()
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    with hub_mode(offline=True):
        try:
            return LeRobotDataset(repo_id, root=root, video_backend=backend)
        except Exception as err:  # lerobot raises many types for a dataset it cannot read
            raise DatasetError(f"{root}: lerobot cannot open it: {one_line(str(err), 300)}") from err


def push(root: Path, opts: PushOptions) -> dict[str, Any]:
    """Upload `root` to the dataset repository opts.repo_id with lerobot's push_to_hub; returns a summary."""
    from huggingface_hub import constants

    started = time.perf_counter()
    check_repo_id(opts.repo_id)
    if not meta.is_dataset(root):
        raise DatasetError(f"{root}: not a LeRobot dataset (no {layout.INFO})")
    user = check_access(opts.repo_id)
    plan = make_plan(root, opts, render=False)  # push_to_hub renders the card itself
    ds = open_dataset(root, opts.repo_id)
    if opts.branch:
        # push_to_hub branches from ds.revision, lerobot's codebase version tag ("v3.0"), which a repository
        # gets only at the end of its first push; None branches from the current head, which always exists
        ds.revision = None
    with hub_mode(offline=False):
        try:
            ds.push_to_hub(branch=opts.branch, tags=plan.tags, license=opts.license,
                           private=True if opts.private else None, **plan.card_kwargs)
        except _hub_failures() as err:
            raise hub_error(opts.repo_id, err, uploading=True) from err
    return {"dataset": str(root), "repo_id": opts.repo_id, "user": user,
            "url": f"{constants.ENDPOINT}/datasets/{opts.repo_id}"
                   + (f"/tree/{opts.branch}" if opts.branch else ""),
            "branch": opts.branch, "private": opts.private, "tags": [LEROBOT_TAG, *plan.tags],
            "files": len(plan.files), "bytes": sum(f.bytes for f in plan.files),
            "seconds": round(time.perf_counter() - started, 3)}
