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
(LeRobot: ``policy_preprocessor_step_*_normalizer_processor.safetensors``; openpi: ``assets/*/norm_stats.json``).
"""

from __future__ import annotations

import json
from pathlib import Path

import torch
from safetensors import safe_open

from .config import GEMMA_VARIANTS, SIGLIP_SO400M, Pi05Config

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
EMBED_TOKENS = "paligemma_with_expert.paligemma.model.language_model.embed_tokens.weight"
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
LEROBOT_MODES = {"QUANTILES": "quantiles", "MEAN_STD": "mean_std", "MIN_MAX": "min_max", "IDENTITY": "identity"}


class CheckpointError(ValueError):
    """A checkpoint whose tensors do not match the model its config describes."""


# ------------------------------------------------------------------------------------------------ layouts
def read_keys(path: Path) -> list[str]:
    with safe_open(str(path), framework="pt") as f:
        return list(f.keys())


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


def config_from_lerobot(cfg: dict, overrides: dict | None = None) -> Pi05Config:
    """Map a LeRobot ``PI05Config`` (``config.json``) to :class:`Pi05Config`.

    Cameras are the ``VISUAL`` input features (plus ``empty_cameras`` placeholders), the state is
    ``observation.state``, the action size comes from ``output_features["action"]``; the vision tower is
    So400m/14 (LeRobot fixes it) at ``image_resolution``."""
    feats_in = cfg.get("input_features") or {}
    feats_out = cfg.get("output_features") or {}
    image_keys = [k for k, f in feats_in.items() if str(f.get("type", "")).upper().endswith("VISUAL")]
    image_keys += [f"observation.images.empty_camera_{i}" for i in range(int(cfg.get("empty_cameras", 0)))]
    max_state = int(cfg.get("max_state_dim", 32))
    max_action = int(cfg.get("max_action_dim", 32))
    state_dim = int((feats_in.get(LEROBOT_STATE_KEY) or {}).get("shape", [max_state])[0])
    action_dim = int((feats_out.get("action") or {}).get("shape", [max_action])[0])
    res = cfg.get("image_resolution", [224, 224])
    if res[0] != res[1]:
        raise CheckpointError(f"PaliGemma needs square images, the config has image_resolution {res}")
    modes = cfg.get("normalization_mapping") or {}
    d = dict(
        action_dim=action_dim, state_dim=state_dim, image_keys=tuple(image_keys) or ("observation.image",),
        state_key=LEROBOT_STATE_KEY, instruction_key="instruction",
        chunk_size=int(cfg.get("chunk_size", 50)), n_action_steps=int(cfg.get("n_action_steps", 50)),
        max_action_dim=max_action, max_state_dim=max_state, image_size=int(res[0]),
        num_inference_steps=int(cfg.get("num_inference_steps", 10)),
        time_beta_alpha=float(cfg.get("time_sampling_beta_alpha", 1.5)),
        time_beta_beta=float(cfg.get("time_sampling_beta_beta", 1.0)),
        time_scale=float(cfg.get("time_sampling_scale", 0.999)),
        time_offset=float(cfg.get("time_sampling_offset", 0.001)),
        min_period=float(cfg.get("min_period", 4e-3)), max_period=float(cfg.get("max_period", 4.0)),
        tokenizer_max_length=int(cfg.get("tokenizer_max_length", 200)),
        freeze_vision=True,
        state_normalization=LEROBOT_MODES.get(str(modes.get("STATE", "QUANTILES")).upper(), "quantiles"),
        action_normalization=LEROBOT_MODES.get(str(modes.get("ACTION", "QUANTILES")).upper(), "quantiles"),
        **SIGLIP_SO400M,
        **_variant(cfg.get("paligemma_variant", "gemma_2b")),
        **_variant(cfg.get("action_expert_variant", "gemma_300m"), "expert_"),
    )
    d.update(overrides or {})
    return Pi05Config.from_dict(d)


def config_from_openpi(cfg: dict, overrides: dict | None = None, state_dim: int | None = None) -> Pi05Config:
    """Map openpi's ``config.json`` of a converted PyTorch model (``action_dim``, ``action_horizon``,
    ``paligemma_variant``, ``action_expert_variant``; all optional) to :class:`Pi05Config`. openpi pads states
    and actions to 32 and writes the unpadded state into the prompt."""
    overrides = dict(overrides or {})
    max_action = int(overrides.get("max_action_dim", 32))
    action_dim = min(int(cfg.get("action_dim", max_action)), max_action)
    horizon = int(cfg.get("action_horizon", 50))
    d = dict(
        action_dim=action_dim, state_dim=int(state_dim or action_dim), image_keys=OPENPI_IMAGE_KEYS,
        state_key="state", chunk_size=horizon, n_action_steps=horizon, max_action_dim=max_action,
        max_state_dim=None, image_size=224, tokenizer_max_length=int(cfg.get("max_token_len", 200)),
        state_normalization="quantiles", action_normalization="quantiles",
        **SIGLIP_SO400M,
        **_variant(cfg.get("paligemma_variant", "gemma_2b")),
        **_variant(cfg.get("action_expert_variant", "gemma_300m"), "expert_"),
    )
    d.update(overrides)
    return Pi05Config.from_dict(d)


# ------------------------------------------------------------------------------------------------ statistics
def lerobot_stats(directory: Path) -> dict[str, dict[str, torch.Tensor]] | None:
    """``{feature: {stat: tensor}}`` from LeRobot's preprocessor normaliser file, if there is one."""
    files = sorted(directory.glob("policy_preprocessor_step_*_normalizer_processor.safetensors"))
    if not files:
        return None
    out: dict[str, dict[str, torch.Tensor]] = {}
    with safe_open(str(files[0]), framework="pt") as f:
        for key in f.keys():
            feature, _, stat = key.rpartition(".")
            out.setdefault(feature, {})[stat] = f.get_tensor(key)
    return out


def openpi_stats(directory: Path) -> dict[str, dict[str, torch.Tensor]] | None:
    """``{"state"|"actions": {stat: tensor}}`` from openpi's ``assets/<asset_id>/norm_stats.json``, if any."""
    files = sorted(directory.glob("assets/*/norm_stats.json")) + sorted(directory.glob("norm_stats.json"))
    if not files:
        return None
    raw = json.loads(files[0].read_text())
    raw = raw.get("norm_stats", raw)
    return {feat: {k: torch.tensor(v, dtype=torch.float32) for k, v in stats.items() if v is not None}
            for feat, stats in raw.items()}


def read_config(directory: Path) -> dict:
    path = directory / "config.json"
    return json.loads(path.read_text()) if path.is_file() else {}
