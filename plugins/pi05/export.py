"""Writing a π0.5 policy as LeRobot's ``pi05`` checkpoint or as openpi's PyTorch checkpoint.

Both stacks build the model from a few names (the Gemma variants) with a fixed SigLIP So400m/14 tower and the
PaliGemma vocabulary, so only a policy of those sizes can be written for them; :func:`blockers` says what keeps
a policy from being described exactly, and nothing is written then. The weights are renamed (our ``model.llm.*``
-> ``paligemma_with_expert.paligemma.model.language_model.*`` and so on, :data:`.checkpoint_io.PREFIXES`;
LeRobot's under a leading ``model.``); both stacks load their files strictly, so the keys π0.5's computation does
not read are written too: PaliGemma's ``lm_head`` (tied to the token embedding: the same values) and the action
expert's ``lm_head`` (no values exist for it: zeros).

* ``lerobot`` (LeRobot 0.4's layout): ``config.json`` (``PI05Config``), ``model.safetensors``, the preprocessor
  (rename, batch, normaliser, the state-in-prompt step, tokenizer, device) and postprocessor (unnormaliser, device)
  with their statistics files. ``dtype: bfloat16`` stores the weights LeRobot runs in bfloat16 as bfloat16 and the
  ones it keeps in float32 (patch and position embeddings, layer norms) as float32, as its
  ``to_bfloat16_for_selected_params`` does.
* ``openpi``: ``model.safetensors`` (``PI0Pytorch`` names), ``config.json`` (what openpi's converter writes, plus
  the train-config fields that the loader cannot infer) and ``assets/<asset_id>/norm_stats.json``.

Statistics are written so that each stack's own formula gives our normaliser's ``(x - offset) / scale`` exactly
(:func:`stats_for`, the inverse of :func:`.normalizer.foreign_affine`).
"""

from __future__ import annotations

import json
from pathlib import Path

import torch
from safetensors.torch import save_file

from . import checkpoint_io as io
from .config import GEMMA_VARIANTS, PALIGEMMA_VOCAB_SIZE, SIGLIP_SO400M, Pi05Config
from .normalizer import LEROBOT_EPS, LEROBOT_MODES, OPENPI_EPS, OPENPI_MODES

FORMATS = ("lerobot", "openpi")
DTYPES = ("float32", "bfloat16")
#: the Gemma variants each stack can build and run, for PaliGemma's decoder ("") and the action expert: both project
#: the image tokens to 2048 (``projection_dim``), so only a 2048-wide decoder runs (LeRobot's ``PI05Config`` accepts
#: ``gemma_300m`` there and then fails on the first forward pass)
VARIANTS = {"lerobot": {"": ("gemma_2b",), "expert_": ("gemma_2b", "gemma_300m")},
            "openpi": {"": ("gemma_2b",), "expert_": ("gemma_2b", "gemma_300m", "dummy")}}
#: parameters LeRobot keeps in float32 when it runs π0.5 in bfloat16 (``to_bfloat16_for_selected_params``)
KEEP_FLOAT32 = ("vision_tower.vision_model.embeddings.patch_embedding.weight",
                "vision_tower.vision_model.embeddings.patch_embedding.bias",
                "vision_tower.vision_model.embeddings.position_embedding.weight",
                "input_layernorm", "post_attention_layernorm", "model.norm")
#: our normaliser mode -> LeRobot's ``NormalizationMode``
LEROBOT_MODE_NAMES = {ours: name for name, (ours, _, _) in LEROBOT_MODES.items()}
EXPERT_LM_HEAD = "paligemma_with_expert.gemma_expert.lm_head.weight"
#: openpi's camera slots, in the order our cameras fill them
OPENPI_CAMERAS = io.OPENPI_IMAGE_KEYS
PRE, POST = "policy_preprocessor", "policy_postprocessor"
STACKS = {"lerobot": "LeRobot", "openpi": "openpi"}


class ExportError(ValueError):
    """A policy that the target format cannot describe exactly; the message says why."""


# ------------------------------------------------------------------------------------------------ what fits
def _variant(cfg: Pi05Config, prefix: str, allowed: tuple[str, ...]) -> str | None:
    dims = {k: getattr(cfg, prefix + k) for k in ("width", "depth", "mlp_dim", "num_heads", "num_kv_heads", "head_dim")}
    return next((n for n in allowed if GEMMA_VARIANTS[n] == dims), None)


def blockers(cfg: Pi05Config, fmt: str) -> list[str]:
    """Why ``fmt``'s stack would build or run this policy differently (empty: it can be written exactly)."""
    out, stack = [], STACKS[fmt]
    if any(getattr(cfg, k) != v for k, v in SIGLIP_SO400M.items()):
        have = {k: getattr(cfg, k) for k in SIGLIP_SO400M}
        out.append(f"the vision tower is {have}; {stack} always builds SigLIP So400m/14 {SIGLIP_SO400M}")
    for prefix, what in (("", "PaliGemma's Gemma"), ("expert_", "the action expert")):
        if _variant(cfg, prefix, VARIANTS[fmt][prefix]) is None:
            out.append(f"{what} has sizes no {stack} Gemma variant for it has (variants: "
                       f"{', '.join(VARIANTS[fmt][prefix])})")
    if cfg.vocab_size != PALIGEMMA_VOCAB_SIZE:
        out.append(f"the vocabulary has {cfg.vocab_size} tokens; {stack} uses PaliGemma's {PALIGEMMA_VOCAB_SIZE} "
                   "(and its tokenizer)")
    if not cfg.resize_with_pad:
        out.append("images are stretched (resize_with_pad false); both stacks resize with padding")
    if fmt == "openpi" and cfg.image_size != 224:
        out.append(f"image_size {cfg.image_size}: openpi resizes every camera to 224")
    if fmt == "openpi" and len(cfg.image_keys) > len(OPENPI_CAMERAS):
        out.append(f"{len(cfg.image_keys)} cameras; openpi's π0.5 has {len(OPENPI_CAMERAS)} slots")
    if fmt == "openpi" and cfg.discrete_state_input and cfg.max_state_dim not in (None, cfg.state_dim):
        out.append(f"the prompt's state is padded to {cfg.max_state_dim} entries; openpi writes the state as it is")
    if fmt == "lerobot" and not cfg.discrete_state_input:
        out.append("the state is kept out of the prompt (discrete_state_input false); LeRobot's π0.5 always writes it")
    if fmt == "lerobot" and cfg.relative_action_mask is not None:
        out.append("relative actions: LeRobot 0.4's π0.5 has none")
    if fmt == "openpi" and cfg.relative_action_mask is not None and any(cfg.relative_action_mask):
        out.append("relative actions are an openpi data transform (DeltaActions), not part of its checkpoint")
    for what in ("state", "action"):
        mode = getattr(cfg, f"{what}_normalization")
        if fmt == "openpi" and mode not in OPENPI_MODES and not (what == "state" and not cfg.discrete_state_input):
            out.append(f"{what} normalisation {mode!r}: openpi has {', '.join(OPENPI_MODES)}")
    if fmt == "openpi" and cfg.state_normalization != cfg.action_normalization and cfg.discrete_state_input:
        out.append("state and action are normalised differently; openpi uses one normalisation for both")
    return out


def option_problems(fmt: str, options: dict) -> list[str]:
    """What is wrong with ``more zoo export -o`` options for ``fmt`` (``dtype``; for openpi also ``asset_id``)."""
    allowed = {"dtype", "asset_id"} if fmt == "openpi" else {"dtype"}
    unknown = sorted(set(options) - allowed)
    if unknown:
        return [f"unknown export options {unknown}; pi05 --format {fmt} takes {sorted(allowed)}"]
    out = []
    if options.get("dtype") is not None and options["dtype"] not in DTYPES:
        out.append(f"dtype {options['dtype']!r}: choose one of {', '.join(DTYPES)}")
    asset_id = options.get("asset_id")
    if asset_id is not None and (not asset_id or asset_id.startswith("/") or ".." in Path(asset_id).parts):
        out.append(f"asset_id {asset_id!r} must be a relative name such as 'myorg/mytask'")
    return out


def export_problems(cfg: Pi05Config, fmt: str, options: dict) -> list[str]:
    """Everything that stops the export of a policy of config ``cfg`` as ``fmt`` with ``options`` (empty: none)."""
    found = option_problems(fmt, options)
    blocked = blockers(cfg, fmt)
    if blocked:
        found.append(f"this π0.5 cannot be written as a {STACKS[fmt]} checkpoint that {STACKS[fmt]} would run the "
                     "same:\n    - " + "\n    - ".join(blocked))
    return found


def check_exportable(cfg: Pi05Config, fmt: str) -> None:
    found = blockers(cfg, fmt)
    if found:
        raise ExportError(f"this π0.5 cannot be written as a {STACKS[fmt]} checkpoint that {STACKS[fmt]} would run "
                          "the same:\n  - "
                          + "\n  - ".join(found))


# ------------------------------------------------------------------------------------------------ statistics
def stats_for(source: str, mode: str, offset: torch.Tensor, scale: torch.Tensor) -> dict[str, torch.Tensor]:
    """Statistics from which ``source``'s formula gives ``(x - offset) / scale`` (the inverse of
    :func:`.normalizer.foreign_affine`). openpi's ``NormStats`` needs ``mean`` and ``std`` even for quantile
    normalisation, which does not read them: there they are the centre and half-width of the quantile range."""
    offset, scale = offset.detach().float().cpu(), scale.detach().float().cpu()
    if mode == "identity":
        return {}
    if source == "lerobot":
        _, lo, hi = LEROBOT_MODES[LEROBOT_MODE_NAMES[mode]]
        if mode == "mean_std":
            return {"mean": offset, "std": scale - LEROBOT_EPS}
        return {lo: offset - scale, hi: offset + scale}
    if mode == "mean_std":
        return {"mean": offset, "std": scale - OPENPI_EPS}
    lo = offset - scale
    return {"q01": lo, "q99": lo + 2 * scale - OPENPI_EPS, "mean": offset, "std": scale}


# ------------------------------------------------------------------------------------------------ weights
def foreign_state(policy, layout: str, dtype: str = "float32") -> dict[str, torch.Tensor]:
    """The model's tensors under ``layout``'s names (normaliser buffers left out; their statistics are files),
    with the keys the stacks load strictly and π0.5 never reads."""
    if dtype not in DTYPES:
        raise ExportError(f"dtype {dtype!r}: choose one of {', '.join(DTYPES)}")
    cfg = policy.config
    out = {}
    for k, v in policy.state_dict().items():
        if k.startswith(io.NORMALIZER_PREFIXES):
            continue
        out[io.foreign_key(k, layout)] = v.detach().cpu()
    lead = "model." if layout == io.LEROBOT else ""
    embed = io.foreign_key(io.PREFIXES[2][0] + "embed_tokens.weight", layout)
    if layout == io.LEROBOT:  # tied to the embedding; LeRobot's strict load_state_dict wants both names
        out[lead + io.PALIGEMMA_LM_HEAD] = out[embed]
    else:  # safetensors' load_model takes one name of a tied pair (a second is "unexpected"); openpi's converter
        out[io.PALIGEMMA_LM_HEAD] = out.pop(embed)  # saves the head, the name sorted first
    want = torch.bfloat16 if dtype == "bfloat16" else torch.float32
    out[lead + EXPERT_LM_HEAD] = torch.zeros(cfg.vocab_size, cfg.expert_width, dtype=want)
    seen: set[int] = set()
    for k, v in out.items():
        if v.is_floating_point():
            v = v.float() if any(s in k for s in KEEP_FLOAT32) else v.to(want)
        v = v.contiguous()
        if v.data_ptr() in seen:  # safetensors refuses shared storage: the tied head gets its own copy
            v = v.clone()
        seen.add(v.data_ptr())
        out[k] = v
    return out


# ------------------------------------------------------------------------------------------------ LeRobot
def lerobot_camera(key: str) -> str:
    """Our camera key -> LeRobot's feature name (``observation.images.<key>`` unless it already is a feature)."""
    return key if key.startswith("observation.") else f"observation.images.{key}"


def lerobot_config(cfg: Pi05Config, dtype: str) -> dict:
    """LeRobot's ``PI05Config`` (``config.json``) for ``cfg``. The prompt's state is padded to ``max_state_dim``
    (our ``None``, no padding, is the state's own size)."""
    size = [3, cfg.image_size, cfg.image_size]
    modes = {"VISUAL": "IDENTITY", "STATE": LEROBOT_MODE_NAMES[cfg.state_normalization],
             "ACTION": LEROBOT_MODE_NAMES[cfg.action_normalization]}
    return {
        "type": "pi05", "n_obs_steps": 1,
        "input_features": {**{lerobot_camera(k): {"type": "VISUAL", "shape": size} for k in cfg.image_keys},
                           io.LEROBOT_STATE_KEY: {"type": "STATE", "shape": [cfg.state_dim]}},
        "output_features": {"action": {"type": "ACTION", "shape": [cfg.action_dim]}},
        "device": "cpu", "use_amp": False, "push_to_hub": False, "repo_id": None, "private": None, "tags": None,
        "license": None,
        "paligemma_variant": _variant(cfg, "", VARIANTS["lerobot"][""]) or "gemma_2b",
        "action_expert_variant": _variant(cfg, "expert_", VARIANTS["lerobot"]["expert_"]) or "gemma_300m",
        "dtype": dtype, "chunk_size": cfg.chunk_size, "n_action_steps": cfg.n_action_steps,
        "max_state_dim": cfg.max_state_dim or cfg.state_dim, "max_action_dim": cfg.max_action_dim,
        "num_inference_steps": cfg.num_inference_steps, "time_sampling_beta_alpha": cfg.time_beta_alpha,
        "time_sampling_beta_beta": cfg.time_beta_beta, "time_sampling_scale": cfg.time_scale,
        "time_sampling_offset": cfg.time_offset, "min_period": cfg.min_period, "max_period": cfg.max_period,
        "rtc_config": None, "image_resolution": [cfg.image_size, cfg.image_size], "empty_cameras": 0,
        "tokenizer_max_length": cfg.tokenizer_max_length, "normalization_mapping": modes,
        "gradient_checkpointing": False, "compile_model": False, "compile_mode": "max-autotune",
        "freeze_vision_encoder": bool(cfg.freeze_vision), "train_expert_only": False,
    }


def _lerobot_processors(policy, lcfg: dict, directory: Path) -> list[str]:
    features = {**lcfg["input_features"], **lcfg["output_features"]}
    stats = {}
    for what, key in (("state", io.LEROBOT_STATE_KEY), ("action", "action")):
        norm = getattr(policy, f"{what}_normalizer")
        for s, v in stats_for("lerobot", getattr(policy.config, f"{what}_normalization"), norm.offset,
                              norm.scale).items():
            stats[f"{key}.{s}"] = v.contiguous()
    pre_file = f"{PRE}_step_2_normalizer_processor.safetensors"
    post_file = f"{POST}_step_0_unnormalizer_processor.safetensors"
    save_file(stats, str(directory / pre_file))
    save_file({k: v for k, v in stats.items() if k.startswith("action.")}, str(directory / post_file))
    norm_cfg = {"eps": LEROBOT_EPS, "features": features, "norm_map": lcfg["normalization_mapping"]}
    device = {"registry_name": "device_processor", "config": {"device": "cpu", "float_dtype": None}}
    pre = {"name": PRE, "steps": [
        {"registry_name": "rename_observations_processor", "config": {"rename_map": {}}},
        {"registry_name": "to_batch_processor", "config": {}},
        {"registry_name": "normalizer_processor", "config": norm_cfg, "state_file": pre_file},
        # LeRobot 0.4 saves this step without its max_state_dim (and would pad to 32 on loading): written here
        {"registry_name": "pi05_prepare_state_tokenizer_processor_step",
         "config": {"max_state_dim": lcfg["max_state_dim"], "task_key": "task"}},
        {"registry_name": "tokenizer_processor", "config": {
            "max_length": lcfg["tokenizer_max_length"], "task_key": "task", "padding_side": "right",
            "padding": "max_length", "truncation": True, "tokenizer_name": "google/paligemma-3b-pt-224"}},
        device]}
    post = {"name": POST, "steps": [
        {"registry_name": "unnormalizer_processor", "config": {**norm_cfg, "features": lcfg["output_features"]},
         "state_file": post_file}, device]}
    (directory / f"{PRE}.json").write_text(json.dumps(pre, indent=2))
    (directory / f"{POST}.json").write_text(json.dumps(post, indent=2))
    return [f"{PRE}.json", pre_file, f"{POST}.json", post_file]


def write_lerobot(policy, directory: Path, dtype: str = "float32", check: bool = True) -> list[str]:
    """Write ``policy`` as a LeRobot 0.4 ``pi05`` checkpoint into ``directory``. ``check=False`` writes a policy of
    sizes LeRobot cannot build (only our loader reads it then, given the sizes as ``overrides``: tests do this)."""
    cfg = policy.config
    if check:
        check_exportable(cfg, "lerobot")
    directory.mkdir(parents=True, exist_ok=True)
    lcfg = lerobot_config(cfg, dtype)
    (directory / "config.json").write_text(json.dumps(lcfg, indent=4))
    save_file(foreign_state(policy, io.LEROBOT, dtype), str(directory / "model.safetensors"),
              metadata={"format": "pt"})
    return ["config.json", "model.safetensors", *_lerobot_processors(policy, lcfg, directory)]


# ------------------------------------------------------------------------------------------------ openpi
def openpi_config(cfg: Pi05Config, dtype: str, asset_id: str) -> dict:
    """What openpi's converter writes (``action_dim`` is the model's padded size), and the ``Pi0Config`` /
    data-config fields its checkpoint does not hold, under the names our loader and openpi's configs use."""
    return {
        "action_dim": cfg.max_action_dim, "action_horizon": cfg.chunk_size,
        "paligemma_variant": _variant(cfg, "", VARIANTS["openpi"][""]) or "gemma_2b",
        "action_expert_variant": _variant(cfg, "expert_", VARIANTS["openpi"]["expert_"]) or "gemma_300m",
        "precision": dtype, "pi05": True, "discrete_state_input": bool(cfg.discrete_state_input),
        "max_token_len": cfg.tokenizer_max_length,
        "use_quantile_norm": cfg.action_normalization == "quantiles",
        "relative_action_mask": list(cfg.relative_action_mask) if cfg.relative_action_mask else None,
        "asset_id": asset_id, "state_dim": cfg.state_dim, "real_action_dim": cfg.action_dim,
        "cameras": dict(zip(OPENPI_CAMERAS, cfg.image_keys)),
    }


def write_openpi(policy, directory: Path, dtype: str = "float32", asset_id: str = "more/edited",
                 check: bool = True) -> list[str]:
    """Write ``policy`` as openpi's PyTorch π0.5 checkpoint into ``directory`` (statistics under
    ``assets/<asset_id>/norm_stats.json``, where ``create_trained_policy`` reads them for that asset id)."""
    cfg = policy.config
    if check:
        check_exportable(cfg, "openpi")
    if not asset_id or asset_id.startswith("/") or ".." in Path(asset_id).parts:
        raise ExportError(f"asset_id {asset_id!r} must be a relative name such as 'myorg/mytask'")
    directory.mkdir(parents=True, exist_ok=True)
    state = foreign_state(policy, io.OPENPI, dtype)
    save_file(state, str(directory / "model.safetensors"), metadata={"format": "pt"})
    (directory / "config.json").write_text(json.dumps(openpi_config(cfg, dtype, asset_id), indent=2))
    norm = {}
    for what, key in (("state", "state"), ("action", "actions")):
        mod = getattr(policy, f"{what}_normalizer")
        mode = getattr(cfg, f"{what}_normalization")
        if mode not in OPENPI_MODES:  # only a state kept out of the prompt gets here (blockers): openpi skips it
            continue
        s = stats_for("openpi", mode, mod.offset, mod.scale)
        if s:
            norm[key] = {k: v.tolist() for k, v in s.items()}
    stats_path = Path("assets") / asset_id / "norm_stats.json"
    (directory / stats_path).parent.mkdir(parents=True, exist_ok=True)
    (directory / stats_path).write_text(json.dumps({"norm_stats": norm}, indent=2))
    return ["model.safetensors", "config.json", str(stats_path)]
