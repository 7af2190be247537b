"""`tactool validate --for-training POLICY`: what lerobot-train (lerobot 0.6.1) will refuse about this dataset for
a policy with its default configuration, found before a GPU hour is spent.

lerobot-train turns the dataset's features into policy features (`dataset_to_policy_features`), hands every
feature but the action to the policy as input, and the policy's constructor calls its config's
`validate_features()`. That part runs here as lerobot's own code: the real config class, fed the dataset's
features, refuses what the training run would. The rest is read from the policies' modeling code, where a
dataset fails only at the first forward pass: Diffusion conditions on observation.state; SmolVLA and pi0 need
the state, an image and a language task, and pad state and action up to max_state_dim / max_action_dim but never
cut them. Building a config downloads nothing (weights and tokenizers are fetched by the models, which are not
built); should it fail anyway, tactool's reading of the 0.6.1 defaults (DEFAULTS) stands in for it.
"""

from __future__ import annotations

import json
import re
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from tactool.errors import one_line
from tactool.validate.context import INFO, Ctx, Level

POLICIES = ("act", "diffusion", "smolvla", "pi0")
STATE, ENV_STATE, ACTION = "observation.state", "observation.environment_state", "action"
STATS = "meta/stats.json"
# lerobot 0.6.1's defaults of what these checks read, for when its config class cannot be built
DEFAULTS: dict[str, dict[str, Any]] = {
    "act": {"normalization_mapping": {"VISUAL": "MEAN_STD", "STATE": "MEAN_STD", "ACTION": "MEAN_STD"}},
    "diffusion": {"crop_shape": None, "resize_shape": None, "drop_n_last_frames": 7,
                  "normalization_mapping": {"VISUAL": "MEAN_STD", "STATE": "MIN_MAX", "ACTION": "MIN_MAX"}},
    "smolvla": {"max_state_dim": 32, "max_action_dim": 32, "empty_cameras": 0,
                "normalization_mapping": {"VISUAL": "IDENTITY", "STATE": "MEAN_STD", "ACTION": "MEAN_STD"}},
    "pi0": {"max_state_dim": 32, "max_action_dim": 32, "empty_cameras": 0,
            "normalization_mapping": {"VISUAL": "IDENTITY", "STATE": "MEAN_STD", "ACTION": "MEAN_STD"}},
}
CONFIG_CLASS = {"act": "ACTConfig", "diffusion": "DiffusionConfig", "smolvla": "SmolVLAConfig", "pi0": "PI0Config"}
NEEDS_STATE = {"diffusion", "smolvla", "pi0"}  # ACT uses observation.state when there is one
VLA = {"smolvla", "pi0"}
STAT_FIELDS = {"MEAN_STD": ("mean", "std"), "MIN_MAX": ("min", "max"), "QUANTILES": ("q01", "q99"),
               "QUANTILE10": ("q10", "q90")}
RESIZE_FIX = "convert with --image-size HxW, or `tactool curate resize --size HxW`, so all views share one size"
VIEW_FIX = "convert with at least one camera or tactile view stored as video or image"
STATE_FIX = "convert from logs with the robot's joint states (a mapping file can name their topic)"
TASK_FIX = "`tactool convert --task TEXT`, or `tactool curate label --episode N --task TEXT`"


@dataclass(frozen=True)
class Finding:
    level: Level
    message: str
    key: str | None = None
    fix: str | None = None
    file: str = INFO


@dataclass(frozen=True)
class Feature:
    """A policy feature as lerobot types it: its FeatureType's name and its shape (images channel-first)."""

    type: str
    shape: tuple[int, ...]


def check(ctx: Ctx, policy: str) -> None:
    """Add, under the current check, every problem lerobot-train would meet training `policy` on the dataset."""
    for f in findings(ctx, policy):
        ctx.add(f.level, f"{policy}: {f.message}" + (f"; fix: {f.fix}" if f.fix else ""), file=f.file, key=f.key)


def findings(ctx: Ctx, policy: str) -> list[Finding]:
    if policy not in POLICIES:
        raise ValueError(f"{policy!r}: not one of {', '.join(POLICIES)}")
    out: list[Finding] = []
    if not ctx.fps > 0:
        out.append(Finding("error", f"fps is {ctx.info.get('fps')!r}: lerobot-train turns the policy's frame "
                           "offsets into timestamps with it", fix="convert with --fps N"))
    typed, refused = policy_features(ctx.features)
    out += [Finding("error", f"lerobot's dataset_to_policy_features refuses it: {why}", key=k) for k, why in refused]
    features = {k: Feature(str(f.type.value), tuple(int(d) for d in f.shape)) for k, f in typed.items()}
    inputs = {k: f for k, f in features.items() if f.type != "ACTION"}
    if ACTION not in features:
        out.append(Finding("error", "no action feature: lerobot-train trains the policy to predict `action`",
                           key=ACTION))
    cfg, why = build_config(policy)
    if cfg is None:
        ctx.skip(f"{policy}: lerobot's {CONFIG_CLASS[policy]} could not be built ({why}); its validate_features "
                 "was applied as tactool reads lerobot 0.6.1")
    refusal = lerobot_refusal(cfg, typed) if cfg is not None else config_refusal(policy, inputs)
    if refusal is not None:
        out.append(explain(policy, refusal, inputs, lerobot=cfg is not None))
    setting = _settings(policy, cfg)
    out += model_findings(policy, setting, inputs, features.get(ACTION))
    if policy in VLA:
        out += task_findings(ctx)
    out += stats_findings(ctx, setting, features)
    out += length_findings(ctx, policy, int(setting("drop_n_last_frames") or 0))
    return out


def policy_features(features: dict[str, dict[str, Any]]) -> tuple[dict[str, Any], list[tuple[str, str]]]:
    """lerobot's dataset_to_policy_features (key -> its PolicyFeature), one feature at a time so that every
    refused one is named."""
    from lerobot.utils.feature_utils import dataset_to_policy_features

    out: dict[str, Any] = {}
    refused: list[tuple[str, str]] = []
    for key, ft in features.items():
        try:
            out.update(dataset_to_policy_features({key: ft}))
        except (ValueError, KeyError, TypeError, IndexError) as err:
            refused.append((key, f"{type(err).__name__}: {one_line(str(err))}"))
    return out, refused


def build_config(policy: str) -> tuple[Any, str | None]:
    """lerobot's config of `policy` with its defaults, or (None, why not)."""
    try:
        from lerobot.policies.factory import make_policy_config

        return make_policy_config(policy, device="cpu"), None
    except Exception as err:  # an import or a config that cannot be built: the fallback reports the same rules
        return None, f"{type(err).__name__}: {one_line(str(err))}"


def lerobot_refusal(cfg: Any, typed: dict[str, Any]) -> str | None:
    """The config's validate_features() on the dataset's policy features, split into inputs and outputs as
    lerobot's make_policy splits them."""
    from lerobot.configs.types import FeatureType

    cfg.output_features = {k: f for k, f in typed.items() if f.type is FeatureType.ACTION}
    cfg.input_features = {k: f for k, f in typed.items() if k not in cfg.output_features}
    try:
        cfg.validate_features()
    except (ValueError, NotImplementedError) as err:
        return str(err)
    return None


def config_refusal(policy: str, inputs: dict[str, Feature]) -> str | None:
    """validate_features() of ACT and Diffusion as lerobot 0.6.1 writes them, in their words (SmolVLA's and
    pi0's only add placeholder features)."""
    images = {k: f.shape for k, f in inputs.items() if f.type == "VISUAL"}
    if policy in ("act", "diffusion") and not images and ENV_STATE not in inputs:
        return "You must provide at least one image or the environment state among the inputs."
    if policy != "diffusion":
        return None
    crop, resize = DEFAULTS[policy]["crop_shape"], DEFAULTS[policy]["resize_shape"]
    for key, shape in images.items() if resize is None and crop is not None else ():
        if crop[0] > shape[1] or crop[1] > shape[2]:
            return (f"`crop_shape` should fit within the image shapes. Got {crop} for `crop_shape` and {shape} "
                    f"for `{key}`.")
    first = next(iter(images), None)
    for key, shape in images.items():
        if first is not None and shape != images[first]:
            return f"`{key}` does not match `{first}`, but we expect all image shapes to match."
    return None


def explain(policy: str, refusal: str, inputs: dict[str, Feature], *, lerobot: bool) -> Finding:
    """A validate_features() refusal as a finding: the feature it names, the image shapes where they matter,
    and what tactool offers to fix it."""
    who = f"lerobot's {CONFIG_CLASS[policy]}.validate_features()" if lerobot else \
        f"{CONFIG_CLASS[policy]}.validate_features() (as tactool reads lerobot 0.6.1)"
    named = re.findall(r"`([^`]+)`", refusal)
    key = next((k for k in named if k in inputs), None)
    images = ", ".join(f"{k} {f.shape[1]}x{f.shape[2]}" for k, f in inputs.items()
                       if f.type == "VISUAL" and len(f.shape) == 3)
    text, fix = f"{who} refuses it: {refusal.rstrip('.')}", None
    if "image shapes to match" in refusal:
        text, fix = f"{text} (images, height x width: {images})", RESIZE_FIX
    elif "crop_shape" in refusal:
        fix = ("store the views larger (convert with --image-size HxW, or `tactool curate resize --size HxW`), or "
               "train with a smaller --policy.crop_shape")
    elif "at least one image" in refusal:
        fix = VIEW_FIX
    return Finding("error", text, key=key, fix=fix)


def _settings(policy: str, cfg: Any) -> Callable[[str], Any]:
    def setting(name: str) -> Any:
        if cfg is None:
            return DEFAULTS[policy].get(name)
        value = getattr(cfg, name, None)
        if name == "normalization_mapping" and isinstance(value, dict):
            return {str(k): str(getattr(v, "value", v)) for k, v in value.items()}
        return value

    return setting


def model_findings(policy: str, setting: Callable[[str], Any], inputs: dict[str, Feature],
                   action: Feature | None) -> list[Finding]:
    """What the policies' modeling code needs beyond validate_features()."""
    out: list[Finding] = []
    state = inputs.get(STATE)
    if state is None and policy in NEEDS_STATE:
        use = "pads it to max_state_dim and projects it" if policy in VLA else "conditions its denoiser on it"
        out.append(Finding("error", f"no {STATE}: the policy {use}", key=STATE, fix=STATE_FIX))
    if policy not in VLA:
        return out
    if not any(f.type == "VISUAL" for f in inputs.values()) and not setting("empty_cameras"):
        out.append(Finding("error", "no image feature: its vision-language model needs at least one view (lerobot "
                           "raises 'All image features are missing from the batch')", fix=VIEW_FIX))
    for key, feature, limit in ((STATE, state, "max_state_dim"), (ACTION, action, "max_action_dim")):
        n, most = (feature.shape[0] if feature and feature.shape else 0), int(setting(limit))
        if n > most:
            out.append(Finding("error", f"{n} dimensions, {CONFIG_CLASS[policy]}.{limit} is {most}: lerobot pads "
                               f"shorter vectors but never cuts longer ones, so its {most}-wide input projection "
                               "fails on this one", key=key,
                               fix=f"at most {most} dimensions (convert with fewer --state-with entries), or train "
                               f"with --policy.{limit}={n} (the pretrained checkpoint then no longer fits)"))
    return out


def task_findings(ctx: Ctx) -> list[Finding]:
    """SmolVLA and pi0 tokenize each frame's task as their language instruction."""
    missing = [e for e in ctx.selected
               if not any(isinstance(t, str) and t.strip() for t in ctx.meta_rows[e].get("tasks") or [])]
    if not missing:
        return []
    shown = ", ".join(map(str, missing[:10])) + (" ..." if len(missing) > 10 else "")
    return [Finding("error", f"{len(missing)} episode(s) without a language task ({shown}): the policy is "
                    "conditioned on the task's text", key="task", fix=TASK_FIX, file="meta/episodes")]


def stats_findings(ctx: Ctx, setting: Callable[[str], Any], features: dict[str, Feature]) -> list[Finding]:
    """lerobot's normalizer raises on a feature whose stats lack what its mode needs, and passes a feature with
    no stats at all through unnormalized."""
    modes = setting("normalization_mapping") or {}
    try:
        stats = json.loads((ctx.root / STATS).read_text())
    except (OSError, ValueError):
        return []  # the stats check reports it
    out: list[Finding] = []
    for key, f in features.items():
        if not (key in (STATE, ENV_STATE, ACTION) or f.type == "VISUAL"):
            continue  # not read by these policies
        mode = str(modes.get(f.type, "IDENTITY"))
        need = STAT_FIELDS.get(mode, ())
        have = stats.get(key) if isinstance(stats, dict) else None
        if need and not isinstance(have, dict):
            out.append(Finding("warning", f"no stats: lerobot's {mode} normalizer passes it through unnormalized",
                               key=key, file=STATS))
        elif lacking := [s for s in need if isinstance(have, dict) and have.get(s) is None]:
            out.append(Finding("error", f"no {' and no '.join(lacking)} in its stats: lerobot's {mode} normalizer "
                               "raises", key=key, file=STATS))
    return out


def length_findings(ctx: Ctx, policy: str, drop: int) -> list[Finding]:
    """lerobot-train's sampler leaves out the last drop_n_last_frames frames of every episode."""
    short = [e for e in ctx.selected if int(ctx.meta_rows[e].get("length") or 0) <= drop]
    if drop <= 0 or not short:
        return []
    return [Finding("warning", f"{len(short)} episode(s) of at most {drop} frames ({', '.join(map(str, short[:10]))}"
                    f"): lerobot-train's sampler leaves out the last {drop} frames of each episode for {policy}, so "
                    "they give no training sample", fix=f"`tactool curate filter --min-frames {drop + 1}`",
                    file="meta/episodes")]
