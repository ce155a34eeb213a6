"""``more inspect`` for LeRobot Diffusion Policy checkpoints: what the loader would find, from the config, the
safetensors header and the processor files alone (the weights are never read; the module whose names and shapes
the header is checked against is built on the meta device, which allocates nothing).

Which LeRobot release wrote it shows in where the normalisation statistics are: LeRobot >= 0.4 saves them in the
preprocessor's normaliser file, earlier releases as buffers in ``model.safetensors``.
"""

from __future__ import annotations

import json
from pathlib import Path

import torch

from more_framework.plugin_api import CheckpointSummary, InspectError, estimate_edit_memory, read_weights_header

from . import checkpoint_io as io
from .config import LeRobotConfigError, LeRobotDiffusionConfig
from .policy import LeRobotDiffusionPolicy


def is_lerobot_diffusion(directory: Path) -> bool:
    """A LeRobot ``diffusion`` checkpoint: its config says so and its weights carry LeRobot's UNet names."""
    directory = Path(directory)
    try:
        cfg = json.loads((directory / "config.json").read_text())
        if cfg.get("type") != "diffusion":
            return False
        tensors = read_weights_header(directory)[0]
    except (OSError, ValueError, InspectError):
        return False
    return any(k.startswith("diffusion.unet.") for k in tensors)


def weight_problems(shapes: dict[str, tuple], expected: dict[str, tuple]) -> list[str]:
    """What keeps LeRobot weights (``{LeRobot key: shape}``) from loading into the policy whose state dict has
    ``expected`` (``{our key: shape}``): names that do not match, then shapes that differ. The loader refuses with
    the first; ``more inspect`` lists them all."""
    ours = {io.our_key(k): s for k, s in shapes.items() if io.our_key(k) is not None}
    missing = sorted(set(expected) - set(ours))
    unexpected = sorted(k for k in shapes if io.our_key(k) is None and not k.startswith(io.LEGACY_PREFIXES))
    out = []
    if missing or unexpected:
        out.append(f"the weights do not match config.json: missing {[io.lerobot_key(k) for k in missing][:8]}, "
                   f"unexpected {unexpected[:8]}")
    bad = [f"{io.lerobot_key(k)} {s} (config gives {expected[k]})" for k, s in ours.items()
           if k in expected and tuple(s) != tuple(expected[k])]
    if bad:
        out.append(f"weights of the wrong shape: {bad[:5]}")
    return out


def _legacy_features(names, features: list[str]) -> dict[str, str]:
    """Feature -> the buffer prefix that holds its statistics in a LeRobot < 0.4 weights file (header names)."""
    return {f: next(iter(stats.values())).partition(".buffer_")[0]  # "normalize_inputs.buffer_x.mean"
            for f, stats in io.legacy_buffers(names, features).items()}


def inspect_lerobot_diffusion(directory: str | Path, *, observation_keys: dict | None = None,
                              norm_stats: str | None = None, device: str = "cuda",
                              dtype: str = "float32") -> CheckpointSummary:
    directory = Path(directory)
    errors: list[str] = []
    notices: list[str] = []
    try:
        raw_cfg = json.loads((directory / "config.json").read_text())
        cfg = LeRobotDiffusionConfig.from_lerobot(raw_cfg, observation_keys or {})
    except (OSError, ValueError, LeRobotConfigError) as e:
        raise InspectError(f"{directory}: cannot be read as a LeRobot Diffusion Policy checkpoint ({e})") from None
    tensors, _, _ = read_weights_header(directory)
    ours = {io.our_key(k): t for k, t in tensors.items() if io.our_key(k) is not None}
    with torch.device("meta"):
        expected = {k: tuple(v.shape) for k, v in LeRobotDiffusionPolicy(cfg).state_dict().items()}
    errors += weight_problems({k: tuple(t.shape) for k, t in tensors.items()}, expected)
    features = [*cfg.input_features, "action"]
    modes = io.norm_map(cfg.lerobot, directory)
    processor = io.processor_stats(directory, norm_stats)
    legacy = _legacy_features(tensors, features)
    if processor is not None:
        release, where = "LeRobot >= 0.4", {f: "preprocessor normaliser file" for f in processor}
    elif legacy:
        release, where = "LeRobot < 0.4", {f: f"{p} buffers in {io.WEIGHTS}" for f, p in legacy.items()}
    else:
        release, where = "LeRobot (no statistics found)", {}
    stats = {}
    for f in features:
        kind = "ACTION" if f == "action" else str(cfg.input_features[f].get("type", "")).upper()
        mode = modes.get(kind, "IDENTITY")
        if f in where:
            stats[f] = f"{where[f]} ({mode})"
        elif mode == "IDENTITY":
            stats[f] = "none needed (IDENTITY)"
        else:
            stats[f] = f"missing ({mode})"
            errors.append(f"no normalisation statistics for {f!r} (mode {mode}): neither a preprocessor normaliser "
                          "file nor LeRobot < 0.4 buffers in model.safetensors")
    n = sum(t.numel for k, t in ours.items())
    trainable = sum(t.numel for k, t in ours.items() if k.startswith("model."))  # the UNet; the encoder is frozen
    notices.append("activations not estimated (the edit's batch of image windows adds to the memory)")
    state = cfg.state_feature
    details = {"release": release,
               "cameras": ", ".join(f"{c} {list(cfg.shape(c))} -> obs {cfg.observation_keys.get(c, '?')!r}"
                                    for c in cfg.cameras) or "none",
               "chunks": f"n_obs_steps {cfg.n_obs_steps}, horizon {cfg.horizon}, n_action_steps {cfg.n_action_steps}",
               "unet": f"down_dims {list(cfg.down_dims)}, {cfg.noise_scheduler_type} with {cfg.num_train_timesteps} "
                       f"train / {cfg.num_inference_steps} inference steps, predicts {cfg.prediction_type}"}
    return CheckpointSummary(
        directory=str(directory), backbone="lerobot_diffusion", layout="lerobot", parameters=n,
        trainable_parameters=trainable, memory=estimate_edit_memory(n, trainable, dtype=dtype, device=device),
        state_dim=cfg.shape(state)[0] if state else None, action_dim=cfg.action_dim, stats=stats,
        notices=notices, errors=errors, details=details)
