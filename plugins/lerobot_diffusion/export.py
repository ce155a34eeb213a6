"""Writing a LeRobot Diffusion Policy checkpoint: from one of our own Diffusion Policies (``diffusion_policy``), or
from a ``lerobot_diffusion`` policy as it was loaded.

Our Diffusion Policy is LeRobot's architecture without images, and LeRobot needs at least an image or an
environment state besides ``observation.state``. So our concatenated observation vector is split: its first
``state_dims`` entries become ``observation.state`` and the rest ``observation.environment_state``. LeRobot
concatenates those two per observation step in that order, so its condition is ours. The rest maps one to one:

- our min-max normaliser becomes LeRobot's ``MIN_MAX`` with ``min``/``max``, its statistics written in
  LeRobot >= 0.4's processor files;
- our DDIM sampling becomes ``noise_scheduler_type: DDIM`` with the same steps;
- FiLM with scale becomes ``use_film_scale_modulation``.

A policy that LeRobot would run differently is refused, with the reason: a final block with other than 8 groups,
or a split that leaves no environment state.
"""

from __future__ import annotations

import json
from pathlib import Path

import torch
from safetensors.torch import save_file

from . import checkpoint_io as io

PRE, POST = "policy_preprocessor", "policy_postprocessor"
NORM_MAP = {"VISUAL": "MEAN_STD", "STATE": "MIN_MAX", "ENV": "MIN_MAX", "ACTION": "MIN_MAX"}


class ExportError(ValueError):
    """A policy that the target format cannot describe exactly; the message says why and what to choose."""


def _processors(features: dict, stats: dict[str, dict[str, torch.Tensor]], directory: Path) -> list[str]:
    """LeRobot >= 0.4's preprocessor (rename, batch, device, normaliser) and postprocessor (unnormaliser, device),
    with their state files."""
    flat = {f"{k}.{s}": v.detach().cpu().float().contiguous() for k, d in stats.items() for s, v in d.items()}
    pre_file, post_file = f"{PRE}_step_3_normalizer_processor.safetensors", f"{POST}_step_0_unnormalizer_processor.safetensors"
    save_file(flat, str(directory / pre_file))
    save_file({k: v for k, v in flat.items() if k.startswith("action.")}, str(directory / post_file))
    device = {"registry_name": "device_processor", "config": {"device": "cpu", "float_dtype": None}}
    pre = {"name": PRE, "steps": [
        {"registry_name": "rename_observations_processor", "config": {"rename_map": {}}},
        {"registry_name": "to_batch_processor", "config": {}}, device,
        {"registry_name": "normalizer_processor", "config": {"eps": 1e-08, "features": features, "norm_map": NORM_MAP},
         "state_file": pre_file}]}
    post = {"name": POST, "steps": [
        {"registry_name": "unnormalizer_processor", "config": {"eps": 1e-08, "features": {"action": features["action"]},
                                                                "norm_map": NORM_MAP}, "state_file": post_file},
        device]}
    (directory / f"{PRE}.json").write_text(json.dumps(pre, indent=2))
    (directory / f"{POST}.json").write_text(json.dumps(post, indent=2))
    return [f"{PRE}.json", pre_file, f"{POST}.json", post_file]


def export_problems(cfg, options: dict) -> list[str]:
    """Why our Diffusion Policy of config ``cfg`` cannot be written as LeRobot's ``diffusion`` checkpoint with these
    export options (``state_dims``), from the config alone; empty when it can."""
    unknown = sorted(set(options) - {"state_dims"})
    if unknown:
        return [f"unknown export options {unknown}; diffusion_policy takes state_dims"]
    out = []
    dims = options.get("state_dims")
    if dims is None:
        out.append(f"give state_dims: how many of the {cfg.obs_dim} observation entries ({', '.join(cfg.obs_keys)}) "
                   "are the robot's state (observation.state); the rest become observation.environment_state (e.g. "
                   "more zoo export REF DIR --format lerobot -o state_dims=2 for Push-T's agent position)")
    elif not str(dims).lstrip("-").isdigit() or not 0 < int(dims) < cfg.obs_dim:
        out.append(f"state_dims must split the {cfg.obs_dim} observation entries ({', '.join(cfg.obs_keys)}) into "
                   f"observation.state and observation.environment_state: 1 .. {cfg.obs_dim - 1}, got {dims} "
                   "(LeRobot's Diffusion Policy needs an environment state or an image)")
    if cfg.n_groups != 8:
        out.append(f"n_groups {cfg.n_groups}: LeRobot's UNet always gives its last block 8 groups, so only a policy "
                   "with n_groups 8 exports exactly")
    if getattr(cfg, "image_keys", ()):
        out.append(f"image observations {list(cfg.image_keys)}: the LeRobot export writes state-only Diffusion "
                   "Policies so far")
    return out


def lerobot_config(cfg, state_dims: int) -> dict:
    """LeRobot's ``DiffusionConfig`` (as ``config.json``) for our :class:`DiffusionPolicyConfig` ``cfg`` (which
    :func:`export_problems` found nothing wrong with)."""
    feat = lambda kind, n: {"type": kind, "shape": [int(n)]}  # noqa: E731
    return {
        "type": "diffusion", "n_obs_steps": cfg.n_obs_steps,
        "input_features": {"observation.state": feat("STATE", state_dims),
                           "observation.environment_state": feat("ENV", cfg.obs_dim - state_dims)},
        "output_features": {"action": feat("ACTION", cfg.action_dim)},
        "device": "cpu", "use_amp": False, "push_to_hub": False, "repo_id": None,
        "horizon": cfg.horizon, "n_action_steps": cfg.n_action_steps,
        "normalization_mapping": dict(NORM_MAP),  # ENV too: LeRobot leaves a feature type it does not name as is
        "drop_n_last_frames": cfg.horizon - cfg.n_action_steps - cfg.n_obs_steps + 1,
        "vision_backbone": "resnet18", "resize_shape": None, "crop_ratio": 1.0, "crop_shape": None,
        "crop_is_random": True, "pretrained_backbone_weights": None, "use_group_norm": True,
        "spatial_softmax_num_keypoints": 32, "use_separate_rgb_encoder_per_camera": False,
        "down_dims": list(cfg.down_dims), "kernel_size": cfg.kernel_size, "n_groups": cfg.n_groups,
        "diffusion_step_embed_dim": cfg.diffusion_step_embed_dim, "use_film_scale_modulation": True,
        "noise_scheduler_type": "DDIM", "num_train_timesteps": cfg.num_train_timesteps,
        "beta_schedule": cfg.beta_schedule, "beta_start": 0.0001, "beta_end": 0.02,
        "prediction_type": cfg.prediction_type, "clip_sample": cfg.clip_sample, "clip_sample_range": 1.0,
        "num_inference_steps": cfg.num_inference_steps, "compile_model": False, "do_mask_loss_for_padding": False,
    }


def export_diffusion_policy(policy, directory: Path, state_dims: int | None = None) -> list[str]:
    """Write our Diffusion Policy as a LeRobot ``diffusion`` checkpoint (LeRobot >= 0.4 layout) into ``directory``."""
    cfg = policy.config
    problems = export_problems(cfg, {} if state_dims is None else {"state_dims": state_dims})
    if problems:
        raise ExportError(problems[0])
    state_dims = int(state_dims)
    lcfg = lerobot_config(cfg, state_dims)
    directory.mkdir(parents=True, exist_ok=True)
    (directory / "config.json").write_text(json.dumps(lcfg, indent=4))
    weights = {io.lerobot_key("model." + k): v.detach().cpu().float().contiguous()
               for k, v in policy.model.state_dict().items()}
    save_file(weights, str(directory / io.WEIGHTS), metadata={"format": "pt"})
    lo, hi = policy.obs_normalizer.low, policy.obs_normalizer.high
    s = state_dims
    stats = {"observation.state": {"min": lo[:s], "max": hi[:s]},
             "observation.environment_state": {"min": lo[s:], "max": hi[s:]},
             "action": {"min": policy.action_normalizer.low, "max": policy.action_normalizer.high}}
    features = {**lcfg["input_features"], **lcfg["output_features"]}
    return ["config.json", io.WEIGHTS, *_processors(features, stats, directory)]


def export_lerobot_diffusion(directory_in: Path, directory: Path) -> list[str]:
    """A ``lerobot_diffusion`` entry is already LeRobot's layout: its LeRobot files, without ours."""
    ours = {"MANIFEST.json", "provenance.json", io.OPTIONS_FILE}
    written = []
    directory.mkdir(parents=True, exist_ok=True)
    for f in sorted(Path(directory_in).iterdir()):
        if f.is_file() and f.name not in ours:
            (directory / f.name).write_bytes(f.read_bytes())
            written.append(f.name)
    return written
