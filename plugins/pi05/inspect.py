"""Describe a π0.5 checkpoint directory (ours, LeRobot's, openpi's) without allocating its weights.

:func:`inspect_pi05` runs the loader's own plan (:func:`.loading.plan_load`: config, statistics, tokenizer,
from the small files), takes every tensor's name, shape and dtype from the safetensors header, checks them
against the π0.5 model of the config built on the meta device (names and shapes only), and estimates the
memory an edit needs. What would stop :meth:`.backbone.Pi05Backbone.load` is reported in ``errors`` rather
than raised, so a broken checkpoint is still described.

Memory (bytes; ``b`` = bytes per element of the edit's dtype, ``N`` all parameters, ``T`` the trainable ones:
everything but the vision tower when it is frozen, as :meth:`.policy.Pi05Policy.editable_parameters`):
``weights N·b + gradients T·b + AdamW 2·T·b + activations``, with activations (:func:`activation_bytes`) a rough
``B · Σ_layers L · b · (10 w + 4 m + 2 H L_kv)`` over the Gemma decoder (``L`` = cameras × patches +
``tokenizer_max_length`` prefix tokens) and the action expert (``L`` = ``chunk_size`` tokens attending to
``L_kv`` = prefix + suffix), ``w`` the width, ``m`` the MLP width, ``H`` the query heads; gradient
checkpointing keeps ``B · L · b · w`` per layer plus one layer's full activations.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import torch

from more_framework.plugin_api import (
    DTYPE_BYTES,
    CheckpointSummary,
    TensorInfo,
    estimate_edit_memory,
    read_weights_header,
)

from . import checkpoint_io as io
from .config import BYTE_TOKENIZER, Pi05Config
from .loading import LoadPlan, plan_load
from .stats import StatsError
from .tokenizer import tokenizer_required_message

#: parameter groups of our layout, by key prefix (the rest of ``model.`` are the action / time projections)
GROUPS = (("vision", "model.vision."), ("projector", "model.projector."), ("llm", "model.llm."),
          ("expert", "model.expert."))


# ------------------------------------------------------------------------------------------------ pieces
def our_tensors(header: dict[str, TensorInfo], layout: str) -> tuple[dict[str, TensorInfo], list[str], list[str]]:
    """The header's tensors under our names: ``(tensors, dropped, unknown)`` (normaliser buffers left out)."""
    if layout == io.OURS:
        mapped = {k: v for k, v in header.items() if not k.startswith(io.NORMALIZER_PREFIXES)}
        return mapped, [], []
    mapped, _, dropped, unknown = io.map_foreign_state(header, layout)
    return mapped, dropped, unknown


def parameter_groups(tensors: dict[str, TensorInfo]) -> dict[str, int]:
    """Parameter counts per part of the model: vision, projector, llm, expert, projections."""
    counts = {name: 0 for name, _ in GROUPS} | {"projections": 0}
    for k, t in tensors.items():
        group = next((name for name, prefix in GROUPS if k.startswith(prefix)), "projections")
        counts[group] += t.numel
    return counts


def activation_bytes(cfg: Pi05Config, batch_size: int, dtype: str, gradient_checkpointing: bool = False) -> int:
    """Rough activation memory of one training batch (formula in the module docstring)."""
    b = DTYPE_BYTES[dtype]
    prefix = len(cfg.image_keys) * cfg.num_patches + cfg.tokenizer_max_length
    streams = [(cfg.depth, prefix, prefix, cfg.width, cfg.mlp_dim, cfg.num_heads),
               (cfg.expert_depth, cfg.chunk_size, prefix + cfg.chunk_size, cfg.expert_width, cfg.expert_mlp_dim,
                cfg.expert_num_heads)]
    if not cfg.freeze_vision:
        streams.append((cfg.vision_depth, len(cfg.image_keys) * cfg.num_patches, cfg.num_patches,
                        cfg.vision_width, cfg.vision_mlp_dim, cfg.vision_heads))
    per_layer = [(depth, tokens * b * (10 * w + 4 * m + 2 * h * kv), tokens * b * w)
                 for depth, tokens, kv, w, m, h in streams]
    if gradient_checkpointing:
        return batch_size * (sum(d * inp for d, _, inp in per_layer) + max(full for _, full, _ in per_layer))
    return batch_size * sum(d * full for d, full, _ in per_layer)


def _shape_errors(plan: LoadPlan, tensors: dict[str, TensorInfo], unknown: list[str]) -> list[str]:
    """The loader's name and shape check, on the meta device (no tensor is allocated)."""
    cfg = dataclasses.replace(plan.config, tokenizer_path=BYTE_TOKENIZER)  # shapes do not depend on it
    from .policy import Pi05Policy

    with torch.device("meta"):
        expected = {k: v.shape for k, v in Pi05Policy(cfg).state_dict().items()}
    present = dict(tensors)
    normalizers = {k: v for k, v in plan.header.items() if k.startswith(io.NORMALIZER_PREFIXES)}
    if plan.layout == io.OURS:
        present.update(normalizers)
    else:  # the loader adds the normaliser buffers from the statistics
        for what, dim in (("state", cfg.state_dim), ("action", cfg.action_dim)):
            for buf in ("offset", "scale"):
                present[f"{what}_normalizer.{buf}"] = TensorInfo("F32", (dim,))
    try:
        io.check_state(expected, present, source=str(plan.directory), layout=plan.layout, unknown=unknown)
    except io.CheckpointError as e:
        return [str(e)]
    return []


def _stats_lines(plan: LoadPlan) -> dict[str, str]:
    if plan.layout == io.OURS:
        return {w: f"in the weights ({w}_normalizer.*, {getattr(plan.config, w + '_normalization')})"
                for w in ("state", "action")}
    out = {}
    for what, use in plan.normalizers.items():
        if use.path is None:
            out[what] = "missing (identity normaliser)"
        else:
            rel = use.path.relative_to(plan.directory) if use.path.is_relative_to(plan.directory) else use.path
            out[what] = f"{rel} ({use.mode})"
    return out


def _details(cfg: Pi05Config, groups: dict[str, int], dropped: list[str], header: dict[str, TensorInfo]) -> dict:
    prompt = ("no state (discrete_state_input false)" if not cfg.discrete_state_input else
              f"state in prompt, padded to {cfg.max_state_dim}" if cfg.max_state_dim else "state in prompt, unpadded")
    dtypes = sorted({t.dtype for t in header.values()})
    d = {"cameras": ", ".join(cfg.image_keys), "padded dims": f"action {cfg.max_action_dim}",
         "chunk": f"{cfg.chunk_size} actions, {cfg.n_action_steps} executed", "prompt": prompt,
         "normalise": f"state {cfg.state_normalization}, action {cfg.action_normalization}",
         "groups": ", ".join(f"{k} {v:,}" for k, v in groups.items()),
         "file": f"{sum(t.nbytes for t in header.values()) / 2 ** 30:.2f} GiB of {'/'.join(dtypes)} tensors"}
    if cfg.relative_action_mask is not None:
        d["relative"] = f"action dims {[i for i, m in enumerate(cfg.relative_action_mask) if m]} relative to the state"
    if dropped:
        d["ignored"] = f"{len(dropped)} unused keys ({sum(header[k].numel for k in dropped if k in header):,} params)"
    return d


# ------------------------------------------------------------------------------------------------ entry
def inspect_pi05(directory: str | Path, *, overrides: dict | None = None, norm_stats: str | None = None,
                 device: str = "cuda", dtype: str = "float32", batch_size: int = 32,
                 gradient_checkpointing: bool = False) -> CheckpointSummary:
    """A :class:`~more_framework.inspect.CheckpointSummary` of a π0.5 checkpoint, reading headers and small
    files only (``overrides`` / ``norm_stats`` as the backbone options; ``dtype`` the edit's training dtype, the
    loader's is float32)."""
    directory = Path(directory)
    header = read_weights_header(directory)[0]
    layout = io.detect_layout(header)
    tensors, dropped, unknown = our_tensors(header, layout)
    groups = parameter_groups(tensors)
    total = sum(groups.values())
    try:
        plan = plan_load(directory, overrides=overrides, norm_stats=norm_stats)
    except (io.CheckpointError, StatsError, ValueError) as e:
        trainable = total - groups["vision"]
        return CheckpointSummary(
            directory=str(directory), backbone="pi05", layout=layout, parameters=total,
            trainable_parameters=trainable, errors=[str(e)],
            memory=estimate_edit_memory(total, trainable, dtype=dtype, device=device),
            details={"groups": ", ".join(f"{k} {v:,}" for k, v in groups.items())})
    cfg = plan.config
    trainable = total - (groups["vision"] if cfg.freeze_vision else 0)
    errors = _shape_errors(plan, tensors, unknown)
    if plan.tokenizer_missing:
        errors.append(tokenizer_required_message(cfg.vocab_size, str(directory)))
    elif plan.tokenizer != BYTE_TOKENIZER and not Path(plan.tokenizer).is_file():
        errors.append(f"tokenizer file not found: {plan.tokenizer} (the backbone option tokenizer_path)")
    tokenizer = (f"needed for the {cfg.vocab_size}-entry vocabulary, not found" if plan.tokenizer_missing else
                 f"{plan.tokenizer} ({cfg.vocab_size}-entry vocabulary)")
    memory = estimate_edit_memory(total, trainable, dtype=dtype, device=device,
                                  activations=activation_bytes(cfg, batch_size, dtype, gradient_checkpointing))
    memory.formula += f"; activations ~B={batch_size}{', gradient checkpointing' if gradient_checkpointing else ''}"
    return CheckpointSummary(
        directory=str(directory), backbone="pi05", layout=layout, parameters=total, trainable_parameters=trainable,
        memory=memory, state_dim=cfg.state_dim, action_dim=cfg.action_dim, stats=_stats_lines(plan),
        tokenizer=tokenizer, notices=list(plan.notices), errors=errors,
        details=_details(cfg, groups, dropped, header))



# ------------------------------------------------------------------------------------------------ task check
def checkpoint_dtypes(directory: str | Path) -> dict[str, str]:
    """The safetensors dtype of every tensor of a π0.5 checkpoint under the policy's state-dict names (foreign
    layouts renamed as the loader renames them; normaliser buffers of ours included)."""
    header = read_weights_header(directory)[0]
    layout = io.detect_layout(header)
    tensors, _, _ = our_tensors(header, layout)
    out = {k: t.dtype for k, t in tensors.items()}
    if layout == io.OURS:
        out.update({k: t.dtype for k, t in header.items() if k.startswith(io.NORMALIZER_PREFIXES)})
    return out


def _dims_source(plan: LoadPlan, what: str) -> str:
    use = plan.normalizers.get(what)
    if plan.layout != io.OURS and use is not None and use.path is not None:
        rel = use.path.relative_to(plan.directory) if use.path.is_relative_to(plan.directory) else use.path
        return f"from its statistics {rel}"
    return "from its config.json"


def _shapes_text(obs_shapes: dict[str, tuple]) -> str:
    return ", ".join(f"{k} {tuple(v)}" for k, v in sorted(obs_shapes.items())) or "none"


def task_mismatches(plan: LoadPlan, obs_shapes: dict[str, tuple], action_dim: int,
                    allow_missing_cameras: bool = False) -> list[str]:
    """Where the planned policy and the task disagree: cameras, state and action sizes (one line each)."""
    cfg, d = plan.config, plan.directory
    out = []
    cams = sorted(k for k, s in obs_shapes.items() if len(s) == 3 and s[-1] == 3)
    hint = ("map the checkpoint's cameras to the task's with policy.options.overrides.image_keys (one task key per "
            "camera, in the checkpoint's order)")
    present = [k for k in cfg.image_keys if k in obs_shapes]
    for key in cfg.image_keys:
        if key not in obs_shapes:
            if allow_missing_cameras and present:
                continue
            extra = ("" if allow_missing_cameras else ", or set policy.options.allow_missing_cameras: true to feed "
                     "it as a masked black image")
            out.append(f"{d}: camera {key!r} of the checkpoint (image_keys {list(cfg.image_keys)}) is not a camera "
                       f"of the task (its cameras: {', '.join(cams) or 'none'}); {hint}{extra}")
        elif key not in cams:
            out.append(f"{d}: camera {key!r} of the checkpoint is the task's observation of shape "
                       f"{tuple(obs_shapes[key])}, not an (H, W, 3) image; {hint}")
    key = cfg.state_key
    shape = obs_shapes.get(key)
    if shape is None or len(shape) != 1:
        got = "missing" if shape is None else f"of shape {tuple(shape)}"
        out.append(f"{d}: state_key {key!r} of the checkpoint is {got} in the task (its observations: "
                   f"{_shapes_text(obs_shapes)}); set policy.options.overrides.state_key to the task's state vector")
    elif int(shape[0]) != cfg.state_dim:
        out.append(f"{d}: state_dim is {cfg.state_dim} ({_dims_source(plan, 'state')}), the task's {key!r} has "
                   f"{int(shape[0])} entries; use a checkpoint trained for this robot's state, or name other "
                   "statistics with policy.options.norm_stats")
    if cfg.action_dim != int(action_dim):
        out.append(f"{d}: action_dim is {cfg.action_dim} ({_dims_source(plan, 'action')}), the task's actions have "
                   f"{int(action_dim)} entries; use a checkpoint trained for this robot's actions, or name other "
                   "statistics with policy.options.norm_stats")
    return out


def tokenizer_problems(plan: LoadPlan) -> list[str]:
    """A vocabulary that needs a tokenizer file and has none, a file that is not there, or one whose vocabulary
    does not fit the embedding."""
    cfg, d = plan.config, plan.directory
    if plan.tokenizer_missing:
        return [f"{d}: {tokenizer_required_message(cfg.vocab_size)}"]
    path = cfg.tokenizer_path
    if path in (None, BYTE_TOKENIZER):
        return []
    if not Path(path).is_file():
        return [f"{d}: tokenizer_path {path} is not a file (policy.options.tokenizer_path)"]
    from .tokenizer import make_tokenizer

    try:
        make_tokenizer(path, cfg.vocab_size)
    except (ImportError, ValueError, OSError, RuntimeError) as e:
        return [f"{d}: tokenizer_path {path}: {e}"]
    return []


def stats_problems(plan: LoadPlan) -> list[str]:
    """Statistics a foreign checkpoint's normalisation needs and does not have (ours keeps them in its weights)."""
    cfg, d = plan.config, plan.directory
    out = []
    for what, use in plan.normalizers.items():
        mode = getattr(cfg, f"{what}_normalization")
        used = what == "action" or cfg.discrete_state_input
        if use.path is None and mode != "identity" and used:
            out.append(f"{d}: no {what} statistics found ({what}_normalization {mode!r} needs them); name the file "
                       "with policy.options.norm_stats (a file, a folder, or an openpi asset id), or set "
                       f"policy.options.overrides.{what}_normalization: identity if the task's {what}s are already "
                       "normalised")
    return out


def check_against_task(directory: str | Path, obs_shapes: dict[str, tuple], action_dim: int, *,
                       overrides: dict | None = None, norm_stats: str | None = None,
                       allow_missing_cameras: bool = False) -> list[str]:
    """Everything that would make this checkpoint fail on the task, from its small files and headers: what the
    loader would refuse (layout, statistics, tensor names and shapes), the tokenizer, the statistics, and the
    cameras, state and action sizes against the task's."""
    directory = Path(directory)
    try:
        header = read_weights_header(directory)[0]
        layout = io.detect_layout(header)
        plan = plan_load(directory, overrides=overrides, norm_stats=norm_stats)
    except (io.CheckpointError, StatsError, ValueError, OSError) as e:
        msg = str(e)
        return [msg if str(directory) in msg else f"{directory}: {msg}"]
    tensors, _, unknown = our_tensors(header, layout)
    return (_shape_errors(plan, tensors, unknown) + tokenizer_problems(plan) + stats_problems(plan)
            + task_mismatches(plan, obs_shapes, action_dim, allow_missing_cameras))
