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

