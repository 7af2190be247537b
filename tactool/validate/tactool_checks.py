"""The checks of tactool's own contract (DESIGN section 3, tactool/schemas/): the feature profile, the gate (and its
recomputation from lossless tactile frames), the phases sidecar, the manifest and per-episode metadata."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from tactool.core.episode import STATE_NAMES
from tactool.core.roles import is_frames, is_image_key, is_tactile_key, tactile_keys
from tactool.dataset.schema import (
    ACTION,
    CONTACT_DELTA,
    CONTACT_GATE,
    CONTACT_RHO,
    EPISODE_META,
    MANIFEST,
    PHASES,
    STATE,
    TACTOOL_META,
    TactileStorage,
    build_features,
)
from tactool.errors import DatasetError, one_line
from tactool.validate.context import F64, GATE_ONLY, INDEX_COLUMNS, INFO, NOT_TACTOOL, Ctx

LOSSLESS_CODECS = {"ffv1", "rawvideo", "png", "huffyuv", "ffvhuff", "utvideo", "qtrle"}
GATE_TOL = 1e-5  # the stored float32 gate against a recomputation


def _check_profile(ctx: Ctx) -> None:
    """Keys, dtypes, shapes and names as tactool writes them (tactool.dataset.schema.build_features)."""
    feats = ctx.features
    if ctx.origin_gate:
        ctx.skip(f"{GATE_ONLY}: only the contact features are tactool's")
        want = {k: v for k, v in build_features({k: (1, 1, 3) for k in ctx.tactile_keys()}, (), "video").items()
                if k in (CONTACT_DELTA, CONTACT_RHO, CONTACT_GATE)}
    else:
        if not isinstance(ctx.info.get("robot_type"), str) or not ctx.info.get("robot_type"):
            ctx.add("error", f"robot_type is {ctx.info.get('robot_type')!r}, not a name", file=INFO)
        shapes = {k: tuple(feats[k].get("shape") or ()) for k in feats if is_image_key(k) and is_frames(feats[k])}
        kinds = {str(feats[k].get("dtype")) for k in shapes if is_tactile_key(k)}
        storage: TactileStorage = "image" if kinds == {"image"} else "video"  # the contract allows either
        names = tuple((feats.get(STATE) or {}).get("names") or STATE_NAMES)
        taxels = {k: tuple(feats[k].get("shape") or ()) for k in feats if is_tactile_key(k) and not is_frames(feats[k])}
        want = build_features(shapes, tuple((feats.get(ACTION) or {}).get("names") or ()), storage, names,
                              arrays=taxels)
        for k in taxels:  # non-image tactile views: flat float32 values named by their place in the sensor
            want[k] = {**want[k], "names": feats[k].get("names")}
        language = {k for k, f in feats.items() if f.get("dtype") == "language"}  # lerobot's own annotations
        for key in sorted(set(feats) - set(want) - set(INDEX_COLUMNS) - language):
            ctx.add("warning", "not part of tactool's profile", file=INFO, key=key)
    for key, spec in want.items():
        have = feats.get(key)
        if have is None:
            ctx.add("error", f"required feature missing ({spec['dtype']} {list(spec['shape'])})", file=INFO, key=key)
            continue
        for part in ("dtype", "shape", "names"):
            a, b = have.get(part), spec[part]
            if (list(a) if isinstance(a, list | tuple) else a) != (list(b) if isinstance(b, list | tuple) else b):
                ctx.add("error", f"{part} is {a}, tactool's profile has {b}", file=INFO, key=key)
        shape = list(have.get("shape") or [])
        if spec["dtype"] in ("video", "image") and (len(shape) != 3 or shape[2] != 3):
            ctx.add("error", f"shape {shape} is not (H, W, 3)", file=INFO, key=key)


def _check_gate(ctx: Ctx) -> None:
    """delta, rho and g within range, delta_0 = rho_0 = 0, rho = max(delta), g = g(rho) (manifest's parameters)."""
    from tactool.core.gate import gate as gate_fn

    params = ctx.gate_params()
    if params is None:
        ctx.skip(f"g against g(rho): no gate parameters ({NOT_TACTOOL if not ctx.is_tactool else MANIFEST})")
    lo, hi = (params.g_min, params.g_max) if params else (0.0, 1.0)
    for e in ctx.selected:
        g, rho, delta = (ctx.column(k, e) for k in (CONTACT_GATE, CONTACT_RHO, CONTACT_DELTA))
        for key, x, a, b in ((CONTACT_GATE, g, lo, hi), (CONTACT_RHO, rho, 0, 1), (CONTACT_DELTA, delta, 0, 1)):
            if x is None or not len(x):
                continue
            if (out := np.flatnonzero(np.any((x < a - 1e-6) | (x > b + 1e-6), axis=1))).size:
                ctx.add("error", f"{x[out[0]].tolist()} outside [{a:g}, {b:g}] ({out.size} frames)",
                        file=ctx.data_file(e), episode=e, frame=int(out[0]), key=key)
            if key != CONTACT_GATE and np.any(x[0] != 0):
                ctx.add("error", f"{x[0].tolist()} at the first frame, where it is 0 by definition",
                        file=ctx.data_file(e), episode=e, frame=0, key=key)
        if rho is not None and delta is not None:
            _differs(ctx, rho, delta.max(axis=1), 1e-7, "rho is not max(delta_left, delta_right)", e, CONTACT_RHO)
        if rho is not None and g is not None and params is not None:
            _differs(ctx, g, gate_fn(rho[:, 0], params), GATE_TOL, "gate is not g(rho) with the manifest's gate "
                     "parameters", e, CONTACT_GATE)
        _check_state_with(ctx, e, {CONTACT_GATE: g, CONTACT_RHO: rho})


def _check_state_with(ctx: Ctx, e: int, contact: dict[str, F64 | None]) -> None:
    """The contact values `--state-with` put in observation.state equal the gate columns."""
    from tactool.core.state_with import CONTACT_NAMES, SOURCE_KEY

    names = list((ctx.features.get(STATE) or {}).get("names") or [])
    state = ctx.column(STATE, e)
    for item, name in CONTACT_NAMES.items():
        x = contact[SOURCE_KEY[item]]
        if name in names and state is not None and x is not None and len(x) == len(state):
            _differs(ctx, state[:, names.index(name)].reshape(-1, 1), x, 0.0,
                     f"observation.state's {name} is not {SOURCE_KEY[item]}", e, STATE)


def _differs(ctx: Ctx, stored: F64, want: F64, tol: float, what: str, e: int, key: str) -> None:
    want = want.reshape(len(want), -1)
    diff = np.abs(stored - want).max(axis=1)
    if (bad := np.flatnonzero(~(diff <= tol))).size:
        k = int(bad[0])
        ctx.add("error", f"{what}: stored {np.round(stored[k], 7).tolist()}, expected {np.round(want[k], 7).tolist()}"
                f" ({bad.size} frames beyond {tol:g}, largest difference {np.nanmax(diff):.3g})",
                file=ctx.data_file(e), episode=e, frame=k, key=key)


def recompute_blocker(ctx: Ctx, gate: bool) -> str | None:
    """Why the gate cannot be recomputed from the stored frames, or None when it can."""
    if not gate:
        return "disabled (--no-gate)"
    if ctx.gate_params() is None:
        return NOT_TACTOOL if not ctx.is_tactool else f"{MANIFEST} records no usable gate parameters"
    if missing := [k for k in ctx.tactile_keys() if k not in ctx.features]:
        return f"no tactile feature {', '.join(missing)}"
    origin = str(ctx.gate_section.get("computed_from", ""))
    if origin.startswith(("decoded video", "stored image")):
        return None  # `tactool gate` computed the stored gate from these very frames
    size = ((ctx.manifest or {}).get("images") or {}).get("size")
    if size:  # convert --image-size or curate resize: the stored frames are not the ones the gate saw
        return (f"the views are stored at {size[0]}x{size[1]} (manifest images.size), the gate was computed from "
                "the raw frames before resizing")
    lossy = []
    for k in ctx.tactile_keys():
        vi = ctx.features[k].get("info") or {}
        codec, pix = str(vi.get("video.codec", "?")), str(vi.get("video.pix_fmt", ""))
        chroma_subsampled = any(s in pix for s in ("420", "422", "411"))
        if ctx.features[k].get("dtype") == "video" and (codec not in LOSSLESS_CODECS or chroma_subsampled):
            lossy.append(f"{k} ({codec} {pix})")
    if lossy:
        return (f"tactile stored as lossy video: {', '.join(lossy)}; the gate was computed from the raw frames at "
                "ingest, and rho from decoded video carries the codec's noise, of the order of rho itself "
                "(DESIGN section 3; `tactool gate codec-error` measures it)")
    return None


def _check_gate_recompute(ctx: Ctx) -> None:
    """The stored delta, rho and gate against a recomputation from the stored (lossless) tactile frames."""
    from tactool.contact.frames_rho import FrameTicker, dataset_deltas
    from tactool.core.gate import gate as gate_fn

    views = ctx.tactile_keys()
    params = ctx.gate_params()
    res = str(ctx.gate_section.get("resolution", "raw"))
    resize = None if res == "raw" else int(res.split("x")[0])
    tick = FrameTicker(sum(int(ctx.meta_rows[e].get("length", 0)) for e in ctx.selected), ctx.tick)
    for e in ctx.selected:
        try:
            d = dataset_deltas(ctx.root, views, ctx.meta_rows[e], resize, tick)
        except DatasetError as err:
            ctx.add("error", f"cannot recompute: {one_line(str(err))}", episode=e, key=views[0] if views else None)
            continue
        d[0] = 0.0  # rho_0 = 0, as at ingest
        rho = d.max(axis=1)
        for key, want in ((CONTACT_DELTA, d), (CONTACT_RHO, rho), (CONTACT_GATE, gate_fn(rho, params))):
            x = ctx.column(key, e)
            if x is not None and len(x) == len(want):
                _differs(ctx, x, want, GATE_TOL, f"differs from the recomputation from {' and '.join(views)}", e,
                         key)


def _check_phases(ctx: Ctx) -> None:
    """meta/tactool/phases.parquet: one row per frame, the phases that the gate and the stored thresholds give."""
    from tactool.core import phases as phases_mod
    from tactool.dataset import phasefile as phases_io

    try:
        stored = phases_io.read(ctx.root)
    except DatasetError as err:
        ctx.add("error", one_line(str(err)), file=PHASES)
        return
    if stored is None:
        ctx.add("warning", "missing (readers compute the phases from the gate instead)", file=PHASES)
        return
    cols, params = stored
    for e in ctx.selected:
        mask = cols["episode_index"] == e
        ph, fi, g = cols["phase"][mask], cols["frame_index"][mask], ctx.column(CONTACT_GATE, e)
        if g is None:
            continue
        if len(ph) != len(g) or np.any(fi != np.arange(len(fi))):
            ctx.add("error", f"{len(ph)} rows, frame_index {'' if np.all(fi == np.arange(len(fi))) else 'not '}"
                    f"contiguous; the episode has {len(g)}", file=PHASES, episode=e)
            continue
        want = phases_mod.compute(np.full(len(g), e), g[:, 0], params)
        if (bad := np.flatnonzero(ph != want)).size:
            ctx.add("error", f"phase {ph[bad[0]]}, the gate gives {want[bad[0]]} ({bad.size} frames)", file=PHASES,
                    episode=e, frame=int(bad[0]))


def _schema_check(ctx: Ctx, name: str, doc: Any, file: str, episode: int | None = None) -> None:
    """Every JSON Schema violation of `doc` against tactool/schemas/`name`, with its path in the document."""
    import jsonschema

    from tactool.schemas import load as load_schema

    validator = jsonschema.Draft202012Validator(load_schema(name))
    for err in sorted(validator.iter_errors(doc), key=lambda x: [str(p) for p in x.absolute_path]):
        where = ".".join(str(p) for p in err.absolute_path) or "(top level)"
        ctx.add("error", f"{where}: {one_line(err.message, 200)}", file=file, episode=episode)


def _check_manifest(ctx: Ctx) -> None:
    """meta/tactool/manifest.json against its schema, info.json and meta/episodes."""
    if ctx.manifest is None:
        ctx.add("error", f"unreadable: {ctx.manifest_error}" if ctx.manifest_error else
                f"missing, but {TACTOOL_META}/ exists", file=MANIFEST)
        return
    man, feats = ctx.manifest, ctx.features
    _schema_check(ctx, "manifest.schema.json", man, MANIFEST)
    for key in ctx.tactile_keys() if "features" in ctx.gate_section else ():
        if key not in feats:
            ctx.add("error", f"gate.features names {key}, which the dataset does not have", file=MANIFEST)
    if ctx.origin_gate:
        return
    tactile = next((feats[k].get("dtype") for k in tactile_keys(feats) if is_frames(feats[k])), None)
    for what, have, want in (("tactile_storage", man.get("tactile_storage"), tactile),
                             ("state_names", man.get("state_names"), (feats.get(STATE) or {}).get("names")),
                             ("action.names", (man.get("action") or {}).get("names"),
                              (feats.get(ACTION) or {}).get("names")),
                             ("sync.fps", (man.get("sync") or {}).get("fps"), ctx.info.get("fps"))):
        if want is not None and have != want:
            ctx.add("error", f"{what} is {have}, {INFO} has {want}", file=MANIFEST)
    sources = [s for s in man.get("sources") or [] if isinstance(s, dict)]
    indices = [s.get("episode_index") for s in sources]
    if dup := sorted({i for i in indices if indices.count(i) > 1}, key=str):
        ctx.add("error", f"sources list episode(s) {dup} more than once", file=MANIFEST)
    if ctx.full and set(indices) != set(ctx.meta_rows):
        missing, extra = sorted(set(ctx.meta_rows) - set(indices)), sorted(set(indices) - set(ctx.meta_rows), key=str)
        ctx.add("error", f"sources cover {len(set(indices))} episodes, meta/episodes has {len(ctx.meta_rows)} "
                f"(missing {missing[:10]}, unknown {extra[:10]})", file=MANIFEST)
    for s in sources:  # the logs are not hashed again (that reads them all); a changed size is cheap to see
        p, size = Path(str(s.get("path", ""))), s.get("size_bytes")
        if isinstance(size, int) and p.is_file() and p.stat().st_size != size:
            ctx.add("warning", f"source log {p} is {p.stat().st_size} bytes now, the manifest records {size}",
                    file=MANIFEST, episode=s.get("episode_index"))


def _check_episode_meta(ctx: Ctx) -> None:
    """meta/tactool/episodes/episode_NNNNNN.json of every episode against its schema, meta/episodes and the
    manifest's sources."""
    sources = {s.get("episode_index"): s for s in (ctx.manifest or {}).get("sources") or [] if isinstance(s, dict)}
    for e in ctx.selected:
        rel = EPISODE_META.format(index=e)
        try:
            doc = json.loads((ctx.root / rel).read_text())
        except FileNotFoundError:
            ctx.add("error", "missing", file=rel, episode=e)
            continue
        except (OSError, ValueError) as err:
            ctx.add("error", f"unreadable: {one_line(str(err))}", file=rel, episode=e)
            continue
        _schema_check(ctx, "episode.schema.json", doc, rel, e)
        if not isinstance(doc, dict):
            continue
        m = ctx.meta_rows[e]
        for what, have, want in (("episode_index", doc.get("episode_index"), e),
                                 ("length", doc.get("length"), m.get("length"))):
            if have != want:
                ctx.add("error", f"{what} is {have}, meta/episodes has {want}", file=rel, episode=e)
        if "task" in doc and doc["task"] not in (m.get("tasks") or [doc["task"]]):
            ctx.add("error", f"task {doc['task']!r} is not the episode's task {m.get('tasks')}", file=rel, episode=e)
        src, path = sources.get(e), (doc.get("source") or {}).get("path")
        if src is not None and path != src.get("path"):
            ctx.add("error", f"source {path} differs from the manifest's {src.get('path')}", file=rel, episode=e)
    folder = ctx.root / TACTOOL_META / "episodes"
    for p in sorted(folder.glob("episode_*.json")) if ctx.full and folder.is_dir() else []:
        stem = p.stem.removeprefix("episode_")
        if not stem.isdigit() or int(stem) not in ctx.meta_rows:
            ctx.add("error", "metadata of an episode that meta/episodes does not list", file=ctx.rel(p))


CHECKS: dict[str, Callable[[Ctx], None]] = {
    "profile": _check_profile, "gate": _check_gate, "gate.recompute": _check_gate_recompute,
    "phases": _check_phases, "manifest": _check_manifest, "episode_meta": _check_episode_meta,
}
