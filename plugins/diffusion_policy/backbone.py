"""The ``diffusion_policy`` backbone plugin: build, save and load Diffusion Policies, and their training recipe."""

from __future__ import annotations

import json
from pathlib import Path

from safetensors.torch import load_file, save_file

from more_framework.plugin_api.interfaces import Backbone

from .config import DiffusionPolicyConfig
from .policy import DiffusionPolicy


class DiffusionPolicyBackbone(Backbone):
    """Diffusion Policy (Chi et al.): 1-D conditional UNet, DDPM training, DDIM sampling."""

    name = "diffusion_policy"

    def build(self, config: dict, *, obs_shapes: dict[str, tuple], action_dim: int) -> DiffusionPolicy:
        cfg = dict(config)
        keys = tuple(cfg.get("obs_keys") or sorted(obs_shapes))
        for k in keys:
            if k not in obs_shapes:
                raise ValueError(f"observation key {k!r} not produced by the task (it has {sorted(obs_shapes)})")
            if len(obs_shapes[k]) != 1:
                raise ValueError(f"diffusion_policy takes vector observations; {k!r} has shape {obs_shapes[k]}")
        cfg["obs_keys"] = keys
        cfg["obs_dim"] = sum(int(obs_shapes[k][0]) for k in keys)
        cfg["action_dim"] = int(action_dim)
        return DiffusionPolicy(DiffusionPolicyConfig.from_dict(cfg))

    def save(self, policy: DiffusionPolicy, directory: Path) -> list[str]:
        directory = Path(directory)
        directory.mkdir(parents=True, exist_ok=True)
        (directory / "config.json").write_text(json.dumps(policy.config.to_dict(), indent=2))
        state = {k: v.detach().cpu().contiguous() for k, v in policy.state_dict().items()}
        save_file(state, str(directory / "model.safetensors"), metadata={"format": "pt", "type": self.name})
        return ["config.json", "model.safetensors"]

    def load(self, directory: Path) -> DiffusionPolicy:
        directory = Path(directory)
        cfg = json.loads((directory / "config.json").read_text())
        if cfg.get("type", self.name) != self.name:
            raise ValueError(f"{directory} holds a {cfg.get('type')!r} checkpoint, not {self.name!r}")
        policy = DiffusionPolicy(DiffusionPolicyConfig.from_dict(cfg))
        state = load_file(str(directory / "model.safetensors"))
        missing, unexpected = policy.load_state_dict(state, strict=False)
        if missing or unexpected:
            raise ValueError(f"checkpoint {directory} does not match its config: missing {missing}, "
                             f"unexpected {unexpected}")
        policy.eval()
        return policy

    def default_training(self) -> dict:
        return {
            "steps": 20000,
            "batch_size": 128,
            "lr": 5e-4,
            "weight_decay": 1e-6,
            "betas": [0.95, 0.999],
            "warmup_steps": 500,
            "ema_power": 0.75,
            "ema_max_decay": 0.9999,
        }
