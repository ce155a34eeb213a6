"""Reading π0.5 checkpoints: our own layout, LeRobot's ``pi05`` policy directories and openpi's PyTorch export.

Layouts of ``model.safetensors`` (told apart by their key names):

* ``more`` (ours): ``model.vision.*``, ``model.projector.*``, ``model.llm.*``, ``model.expert.*``,
  ``model.action_in_proj.*`` ... plus ``state_normalizer.*`` / ``action_normalizer.*``.
* ``openpi`` (``PI0Pytorch`` with ``pi05=True``): ``paligemma_with_expert.paligemma.model.vision_tower.vision_model.*``,
  ``...paligemma.model.multi_modal_projector.linear.*``, ``...paligemma.model.language_model.*``,
  ``paligemma_with_expert.gemma_expert.model.*``, ``action_in_proj.*``, ``time_mlp_in.*`` ...
* ``lerobot`` (``PI05Policy``): the openpi keys under a leading ``model.``.

Inside those prefixes the names are the same (Hugging Face SigLIP / Gemma names), so the mapping is a prefix
rename. Older transformers versions nested PaliGemma differently (``paligemma.language_model.model.*``,
``paligemma.vision_tower.*``); those aliases are accepted too. Keys the π0.5 computation never reads are
dropped: the expert's ``lm_head`` (a vocabulary head over the action tokens, unused by flow matching), an
expert ``embed_tokens``, and PaliGemma's ``lm_head`` (tied to ``embed_tokens``; used as the embedding when the
checkpoint stored only the head). Normalisation statistics live outside the weights in both foreign layouts
(LeRobot: ``policy_preprocessor_step_*_normalizer_processor.safetensors``; openpi: ``assets/**/norm_stats.json``;
see :mod:`.stats`). What a foreign config leaves unsaid and the loader has to assume is collected as notices
that the loader prints (:mod:`.loading`).
"""

from __future__ import annotations

import json
from pathlib import Path

import torch

from more_framework.plugin_api import read_safetensors_header

from . import stats as _stats
from .config import GEMMA_VARIANTS, SIGLIP_SO400M, Pi05Config
from .normalizer import LEROBOT_MODES as _LEROBOT_NORMALIZATION
from .stats import pipeline_step

OURS, LEROBOT, OPENPI = "more", "lerobot", "openpi"

#: our key prefix -> openpi key prefix (LeRobot adds a leading "model.")
PREFIXES: list[tuple[str, str]] = [
    ("model.vision.", "paligemma_with_expert.paligemma.model.vision_tower.vision_model."),
    ("model.projector.", "paligemma_with_expert.paligemma.model.multi_modal_projector.linear."),
    ("model.llm.", "paligemma_with_expert.paligemma.model.language_model."),
    ("model.expert.", "paligemma_with_expert.gemma_expert.model."),
    ("model.action_in_proj.", "action_in_proj."),
    ("model.action_out_proj.", "action_out_proj."),
    ("model.time_mlp_in.", "time_mlp_in."),
    ("model.time_mlp_out.", "time_mlp_out."),
]

#: older transformers names (PaliGemma before 4.52) -> current names
LEGACY_ALIASES: list[tuple[str, str]] = [
    ("paligemma_with_expert.paligemma.language_model.model.", "paligemma_with_expert.paligemma.model.language_model."),
    ("paligemma_with_expert.paligemma.language_model.lm_head.", "paligemma_with_expert.paligemma.lm_head."),
    ("paligemma_with_expert.paligemma.vision_tower.", "paligemma_with_expert.paligemma.model.vision_tower."),
    ("paligemma_with_expert.paligemma.multi_modal_projector.",
     "paligemma_with_expert.paligemma.model.multi_modal_projector."),
]

PALIGEMMA_LM_HEAD = "paligemma_with_expert.paligemma.lm_head.weight"
#: keys of foreign checkpoints that π0.5's computation never reads
UNUSED_KEYS = {
    PALIGEMMA_LM_HEAD,
    "paligemma_with_expert.gemma_expert.lm_head.weight",
    "paligemma_with_expert.gemma_expert.model.embed_tokens.weight",
}
NORMALIZER_PREFIXES = ("state_normalizer.", "action_normalizer.")

#: default camera names of openpi's π0.5 models
OPENPI_IMAGE_KEYS = ("base_0_rgb", "left_wrist_0_rgb", "right_wrist_0_rgb")
LEROBOT_STATE_KEY = "observation.state"
#: LeRobot ``NormalizationMode`` -> our normaliser mode (the formulas: :func:`.normalizer.foreign_affine`)
LEROBOT_MODES = {name: ours for name, (ours, _, _) in _LEROBOT_NORMALIZATION.items()}


class CheckpointError(ValueError):
    """A checkpoint whose tensors do not match the model its config describes."""


# ------------------------------------------------------------------------------------------------ layouts
def read_keys(path: Path) -> list[str]:
    """The tensor names of a safetensors file, from its header only (nothing else is read)."""
    return sorted(read_safetensors_header(path)[0])


def detect_layout(keys) -> str:
    """``more`` / ``lerobot`` / ``openpi`` from the key names; :class:`CheckpointError` if none fits."""
    keys = list(keys)
    if any(k.startswith("model.paligemma_with_expert.") for k in keys):
        return LEROBOT
    if any(k.startswith("paligemma_with_expert.") for k in keys):
        return OPENPI
    if any(k.startswith(("model.llm.", "model.expert.", "model.vision.")) for k in keys):
        return OURS
    raise CheckpointError("not a π0.5 checkpoint: no key starts with 'model.llm.', 'paligemma_with_expert.' or "
                          f"'model.paligemma_with_expert.' (first keys: {sorted(keys)[:5]})")


def foreign_key(our_key: str, layout: str) -> str:
    """The name of one of our keys in ``layout`` (for messages and for writing that layout)."""
    if layout == OURS:
        return our_key
    for ours, theirs in PREFIXES:
        if our_key.startswith(ours):
            k = theirs + our_key[len(ours):]
            return "model." + k if layout == LEROBOT else k
    return our_key


def _canonical(key: str, layout: str) -> str:
    """A foreign key without LeRobot's ``model.`` and with legacy PaliGemma nesting renamed."""
    if layout == LEROBOT and key.startswith("model."):
        key = key[len("model."):]
    for old, new in LEGACY_ALIASES:
        if key.startswith(old):
            return new + key[len(old):]
    return key


def map_foreign_state(state: dict[str, torch.Tensor], layout: str):
    """Rename a LeRobot / openpi state dict to our names.

    Returns ``(mapped, original_names, dropped, unknown)``: our-named tensors, their names in the file, the
    unused keys that were dropped, and keys that map to nothing (reported as unexpected)."""
    mapped, names, dropped, unknown = {}, {}, [], []
    canon = {_canonical(k, layout): k for k in state}
    for ck, orig in canon.items():
        if ck in UNUSED_KEYS:
            dropped.append(orig)
            continue
        for ours, theirs in PREFIXES:
            if ck.startswith(theirs):
                ok = ours + ck[len(theirs):]
                mapped[ok], names[ok] = state[orig], orig
                break
        else:
            unknown.append(orig)
    embed = PREFIXES[2][0] + "embed_tokens.weight"
    if embed not in mapped and PALIGEMMA_LM_HEAD in canon:  # tied weights stored only as the head
        mapped[embed], names[embed] = state[canon[PALIGEMMA_LM_HEAD]], canon[PALIGEMMA_LM_HEAD]
        dropped.remove(canon[PALIGEMMA_LM_HEAD])
    return mapped, names, dropped, unknown


def _listing(keys: list[str], n: int = 5) -> str:
    head = ", ".join(keys[:n])
    return head + (f", ... and {len(keys) - n} more" if len(keys) > n else "")


def check_state(expected: dict[str, torch.Size], state: dict[str, torch.Tensor], *, source: str, layout: str,
                names: dict[str, str] | None = None, unknown: list[str] | None = None) -> None:
    """Raise :class:`CheckpointError` naming missing, unexpected and wrongly shaped tensors (first few + counts)."""
    names = names or {}
    missing = sorted(foreign_key(k, layout) for k in expected if k not in state)
    unexpected = sorted([names.get(k, k) for k in state if k not in expected] + list(unknown or []))
    wrong = [k for k in state if k in expected and tuple(state[k].shape) != tuple(expected[k])]
    shapes = sorted(f"{names.get(k, foreign_key(k, layout))}: checkpoint {tuple(state[k].shape)} vs model "
                    f"{tuple(expected[k])}" for k in wrong)
    if not (missing or unexpected or shapes):
        return
    lines = [f"checkpoint {source} ({layout} layout) does not match the π0.5 model of its config:"]
    if missing:
        lines.append(f"  {len(missing)} missing keys (the model has them, the checkpoint does not): "
                     f"{_listing(missing)}")
    if unexpected:
        lines.append(f"  {len(unexpected)} unexpected keys (in the checkpoint, not in the model): "
                     f"{_listing(unexpected)}")
    if shapes:
        lines.append(f"  {len(shapes)} shape mismatches: {_listing(shapes, 3)}")
    raise CheckpointError("\n".join(lines))


# ------------------------------------------------------------------------------------------------ configs
def _variant(name: str, prefix: str = "") -> dict:
    if name not in GEMMA_VARIANTS:
        raise CheckpointError(f"unknown Gemma variant {name!r} (known: {sorted(GEMMA_VARIANTS)})")
    v = GEMMA_VARIANTS[name]
    return {prefix + k: v[k] for k in ("width", "depth", "mlp_dim", "num_heads", "num_kv_heads", "head_dim")}


def _real_dim(what: str, cfg_dim: int, padded: int, stats_dim: int | None, overridden: bool,
              notices: list[str]) -> int:
    """The real (unpadded) ``state`` / ``action`` size: the config's, unless the config gives the model's padded
    size and the statistics a smaller one (openpi writes ``action_dim: 32``; LeRobot pads a missing feature)."""
    if overridden or stats_dim is None or stats_dim == cfg_dim:
        return cfg_dim
    if cfg_dim == padded and stats_dim < padded:
        notices.append(f"{what}_dim: the config's {cfg_dim} is the model's padded size; using the {stats_dim} "
                       f"dimensions of the {what} statistics")
        return stats_dim
    if stats_dim > cfg_dim:  # openpi and LeRobot both slice longer statistics to the data
        return cfg_dim
    raise CheckpointError(f"the config gives {what}_dim {cfg_dim} but the {what} statistics have {stats_dim} "
                          f"entries; set the real size with the backbone option overrides: {{{what}_dim: N}}")


def _lerobot_mode(name, what: str) -> str:
    """Our mode name for a LeRobot ``NormalizationMode`` (``QUANTILE10`` included); unknown ones are refused."""
    key = str(name).upper().removeprefix("NORMALIZATIONMODE.")
    if key not in LEROBOT_MODES:
        raise CheckpointError(f"LeRobot {what} normalisation mode {name!r} is not supported (supported: "
                              f"{sorted(LEROBOT_MODES)})")
    return LEROBOT_MODES[key]


def lerobot_norm_map(cfg: dict, pipeline: dict | None = None) -> dict[str, str]:
    """LeRobot's ``{"STATE": mode, "ACTION": mode}`` as trained: the preprocessor's normaliser step if saved,
    else ``normalization_mapping`` (a feature type it does not name is not normalised, as in LeRobot), else
    ``PI05Config``'s default (quantiles)."""
    step = pipeline_step(pipeline or {}, "normalizer_processor")
    if step and isinstance((step.get("config") or {}).get("norm_map"), dict):
        mapping = step["config"]["norm_map"]
    elif "normalization_mapping" in cfg:
        mapping = cfg.get("normalization_mapping") or {}
    else:
        mapping = {"STATE": "QUANTILES", "ACTION": "QUANTILES"}
    return {k: str(mapping.get(k, "IDENTITY")) for k in ("STATE", "ACTION")}


def _lerobot_prompt_padding(cfg: dict, pipeline: dict, max_state: int, state_dim: int,
                            notices: list[str]) -> int | None:
    """How many state entries LeRobot wrote into the prompt: releases since its relative-action support (config
    key ``use_relative_actions``, April 2026) write the state as it is; older ones cannot be told apart by their
    files (the padding to ``max_state_dim`` was removed in March 2026), so padding is assumed, with a notice."""
    if "use_relative_actions" in cfg or pipeline_step(pipeline, "relative_actions_processor"):
        return None
    if state_dim < max_state:  # padding changes the prompt only for a shorter state
        notices.append(f"LeRobot config without use_relative_actions (a release before April 2026): assuming the prompt "
                       f"state is zero-padded to max_state_dim={max_state} as LeRobot did before March 2026; for a "
                       "checkpoint trained with a LeRobot of March 2026 pass overrides: {max_state_dim: null}")
    return max_state


def _relative_mask(action_dim: int, exclude: list | None, names: list | None) -> tuple[bool, ...]:
    """LeRobot's ``RelativeActionsProcessorStep._build_mask``: a dimension stays absolute when one of
    ``exclude`` equals or occurs in its (lower-cased) name; all are relative without names or exclusions."""
    tokens = [str(t).lower() for t in (exclude or []) if t]
    if not tokens or names is None:
        return (True,) * action_dim
    mask = [not any(t == str(n).lower() or t in str(n).lower() for t in tokens) for n in list(names)[:action_dim]]
    return tuple(mask + [True] * (action_dim - len(mask)))


def _lerobot_relative(cfg: dict, pipeline: dict, action_dim: int, notices: list[str]) -> tuple[bool, ...] | None:
    """The relative-action mask of a LeRobot checkpoint (``use_relative_actions``), or ``None``; SE(3) pose
    groups are refused (composing poses is not implemented)."""
    step = pipeline_step(pipeline, "relative_actions_processor")
    rel = (step or {}).get("config") or {
        "enabled": cfg.get("use_relative_actions", False),
        "exclude_joints": cfg.get("relative_exclude_joints", ["gripper"]),
        "action_names": cfg.get("action_feature_names")}
    if not rel.get("enabled", cfg.get("use_relative_actions", False)):
        return None
    if cfg.get("relative_se3_pose_groups"):
        raise CheckpointError(f"this LeRobot checkpoint composes the end-effector poses {cfg['relative_se3_pose_groups']} "
                              "in SE(3) (relative_se3_pose_groups); only component-wise relative actions are supported")
    mask = _relative_mask(action_dim, rel.get("exclude_joints"), rel.get("action_names"))
    kept = [i for i, m in enumerate(mask) if not m]
    notices.append(f"relative actions (use_relative_actions): action dimensions {[i for i, m in enumerate(mask) if m]} "
                   f"are predicted relative to the state, {kept or 'none'} absolute"
                   + ("" if rel.get("action_names") is not None else " (no action_feature_names saved: all relative)"))
    return mask


def config_from_lerobot(cfg: dict, overrides: dict | None = None, *, stats_dims=(None, None),
                        pipeline: dict | None = None, notices: list[str] | None = None) -> Pi05Config:
    """Map a LeRobot ``PI05Config`` (``config.json``) to :class:`Pi05Config`.

    Cameras are the ``VISUAL`` input features (plus ``empty_cameras`` placeholders), the state is
    ``observation.state``, the action size comes from ``output_features["action"]`` (the statistics' sizes
    where those are the padded ones); the vision tower is So400m/14 (LeRobot fixes it) at ``image_resolution``.
    Normalisation, prompt padding and relative actions follow what the checkpoint was trained with (see
    :func:`lerobot_norm_map`, :func:`_lerobot_prompt_padding`, :func:`_lerobot_relative`); what had to be
    assumed is appended to ``notices``."""
    notices = [] if notices is None else notices
    overrides, pipeline = dict(overrides or {}), pipeline or {}
    feats_in = cfg.get("input_features") or {}
    feats_out = cfg.get("output_features") or {}
    image_keys = [k for k, f in feats_in.items() if str(f.get("type", "")).upper().endswith("VISUAL")]
    image_keys += [f"observation.images.empty_camera_{i}" for i in range(int(cfg.get("empty_cameras", 0)))]
    max_state = int(cfg.get("max_state_dim", 32))
    max_action = int(cfg.get("max_action_dim", 32))
    state_dim = _real_dim("state", int((feats_in.get(LEROBOT_STATE_KEY) or {}).get("shape", [max_state])[0]),
                          max_state, stats_dims[0], "state_dim" in overrides, notices)
    action_dim = _real_dim("action", int((feats_out.get("action") or {}).get("shape", [max_action])[0]),
                           max_action, stats_dims[1], "action_dim" in overrides, notices)
    res = cfg.get("image_resolution", [224, 224])
    if res[0] != res[1]:
        raise CheckpointError(f"PaliGemma needs square images, the config has image_resolution {res}")
    modes = lerobot_norm_map(cfg, pipeline)
    d = dict(
        action_dim=action_dim, state_dim=state_dim, image_keys=tuple(image_keys) or ("observation.image",),
        state_key=LEROBOT_STATE_KEY, instruction_key="instruction",
        chunk_size=int(cfg.get("chunk_size", 50)), n_action_steps=int(cfg.get("n_action_steps", 50)),
        max_action_dim=max_action, image_size=int(res[0]),
        num_inference_steps=int(cfg.get("num_inference_steps", 10)),
        time_beta_alpha=float(cfg.get("time_sampling_beta_alpha", 1.5)),
        time_beta_beta=float(cfg.get("time_sampling_beta_beta", 1.0)),
        time_scale=float(cfg.get("time_sampling_scale", 0.999)),
        time_offset=float(cfg.get("time_sampling_offset", 0.001)),
        min_period=float(cfg.get("min_period", 4e-3)), max_period=float(cfg.get("max_period", 4.0)),
        tokenizer_max_length=int(cfg.get("tokenizer_max_length", 200)),
        freeze_vision=True,
        discrete_state_input=bool(cfg.get("discrete_state_input", True)),  # LeRobot's π0.5 always writes it
        state_bins_clip=False,
        state_normalization=_lerobot_mode(modes["STATE"], "state"),
        action_normalization=_lerobot_mode(modes["ACTION"], "action"),
        **SIGLIP_SO400M,
        **_variant(cfg.get("paligemma_variant", "gemma_2b")),
        **_variant(cfg.get("action_expert_variant", "gemma_300m"), "expert_"),
    )
    if "max_state_dim" not in overrides:
        d["max_state_dim"] = _lerobot_prompt_padding(cfg, pipeline, max_state,
                                                     int(overrides.get("state_dim", state_dim)), notices)
    if "relative_action_mask" not in overrides:
        d["relative_action_mask"] = _lerobot_relative(cfg, pipeline, int(overrides.get("action_dim", action_dim)),
                                                      notices)
    d.update(overrides)
    return Pi05Config.from_dict(d)


def _weights_action_dim(shapes: dict[str, tuple] | None) -> int | None:
    """The model's padded action size as the weights say (``action_in_proj.weight`` is ``(width, dim)``)."""
    for k, shape in (shapes or {}).items():
        if k.endswith("action_in_proj.weight") and len(shape) == 2:
            return int(shape[1])
    return None


#: openpi's released fine-tunes whose training config sets ``discrete_state_input`` otherwise than π0.5's default:
#: the asset id their statistics are stored under (``assets/<asset id>/norm_stats.json``) -> (config name, value)
OPENPI_RELEASES = {"physical-intelligence/libero": ("pi05_libero", False)}


def _openpi_discrete_state(cfg: dict, notices: list[str], asset_id: str | None = None) -> bool:
    """``discrete_state_input`` as the config records it; else as the training config of the openpi release whose
    statistics the checkpoint carries (``OPENPI_RELEASES``: ``pi05_libero`` was trained with ``False``); else
    π0.5's default (``True``). openpi's PyTorch export writes only action_dim / action_horizon / the variants, so
    the last two are said in a notice."""
    if "discrete_state_input" in cfg:
        return bool(cfg["discrete_state_input"])
    if asset_id in OPENPI_RELEASES:
        name, value = OPENPI_RELEASES[asset_id]
        notices.append(f"openpi config.json does not record discrete_state_input: {str(value).lower()}, as openpi's "
                       f"{name} training config sets it (the checkpoint's statistics are {asset_id}'s); for a "
                       f"checkpoint trained otherwise on that data pass overrides: {{discrete_state_input: "
                       f"{str(not value).lower()}}}")
        return value
    notices.append("openpi config.json does not record discrete_state_input: assuming True (π0.5's default, the state "
                   "is written into the prompt). openpi's pi05_libero was trained with False: for a checkpoint trained "
                   "so pass overrides: {discrete_state_input: false}")
    return True


def config_from_openpi(cfg: dict, overrides: dict | None = None, state_dim: int | None = None, *,
                       stats_dims=None, weight_shapes: dict[str, tuple] | None = None,
                       notices: list[str] | None = None, asset_id: str | None = None) -> Pi05Config:
    """Map openpi's ``config.json`` of a converted PyTorch model (``action_dim``, ``action_horizon``,
    ``paligemma_variant``, ``action_expert_variant``; all optional) to :class:`Pi05Config`.

    openpi's ``action_dim`` is the model's padded size (32): the padded size is taken from the weights
    (``action_in_proj``) and the real state / action sizes from the statistics (``stats_dims``, or the legacy
    ``state_dim``). openpi writes the unpadded state into the prompt when ``discrete_state_input`` (recorded in
    the config or assumed, see :func:`_openpi_discrete_state`) and normalises with quantiles for π0.5 (mean/std
    where the config says ``use_quantile_norm: false``). Relative (delta) actions are openpi data transforms the
    config does not record: absolute actions are assumed, with a notice, unless overridden."""
    notices = [] if notices is None else notices
    overrides = dict(overrides or {})
    s_dim, a_dim = stats_dims if stats_dims is not None else (state_dim, None)
    max_action = int(overrides.get("max_action_dim") or _weights_action_dim(weight_shapes)
                     or cfg.get("action_dim") or 32)
    action_dim = _real_dim("action", min(int(cfg.get("action_dim", max_action)), max_action), max_action, a_dim,
                           "action_dim" in overrides, notices)
    horizon = int(cfg.get("action_horizon", 50))
    mode = "quantiles" if cfg.get("use_quantile_norm", True) else "mean_std"
    d = dict(
        action_dim=action_dim, state_dim=int(s_dim or action_dim), image_keys=OPENPI_IMAGE_KEYS,
        state_key="state", chunk_size=horizon, n_action_steps=horizon, max_action_dim=max_action,
        max_state_dim=None, image_size=224, tokenizer_max_length=int(cfg.get("max_token_len", 200)),
        state_bins_clip=False,
        state_normalization=mode, action_normalization=mode,
        **SIGLIP_SO400M,
        **_variant(cfg.get("paligemma_variant", "gemma_2b")),
        **_variant(cfg.get("action_expert_variant", "gemma_300m"), "expert_"),
    )
    if "discrete_state_input" not in overrides:
        d["discrete_state_input"] = _openpi_discrete_state(cfg, notices, asset_id)
    if "relative_action_mask" not in overrides and "relative_action_mask" not in cfg:
        notices.append("openpi config.json does not record delta-action transforms: assuming absolute actions (for a "
                       "checkpoint trained with DeltaActions pass overrides: {relative_action_mask: [...]})")
    elif "relative_action_mask" in cfg:
        d["relative_action_mask"] = cfg["relative_action_mask"]
    d.update(overrides)
    return Pi05Config.from_dict(d)


# ------------------------------------------------------------------------------------------------ statistics
def lerobot_stats(directory: Path, option: str | None = None) -> dict[str, dict[str, torch.Tensor]] | None:
    """``{feature: {stat: tensor}}`` from LeRobot's preprocessor normaliser file, if there is one (see
    :mod:`.stats`: several candidates are refused unless ``option`` names one)."""
    path = _stats.choose(_stats.lerobot_candidates(directory), Path(directory), option, None)
    return _stats.read_lerobot(path) if path is not None else None


def openpi_stats(directory: Path, option: str | None = None) -> dict[str, dict[str, torch.Tensor]] | None:
    """``{"state"|"actions": {stat: tensor}}`` from openpi's ``norm_stats.json`` at any depth under ``assets/``
    (``assets/<org>/<dataset>/norm_stats.json``), if any (several are refused unless ``option`` names one)."""
    path = _stats.choose(_stats.openpi_candidates(directory), Path(directory), option, _stats.OPENPI_STATS_NAME)
    return _stats.read_openpi(path) if path is not None else None


def read_config(directory: Path) -> dict:
    path = directory / "config.json"
    return json.loads(path.read_text()) if path.is_file() else {}
