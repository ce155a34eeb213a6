"""The ``pi05`` backbone plugin: build, save and load π0.5 policies, and their fine-tuning recipe."""

from __future__ import annotations

import json
import logging
from pathlib import Path

import torch
from safetensors.torch import load_file, save_file

from more_framework.plugin_api.interfaces import Backbone

from . import checkpoint_io as io
from .config import Pi05Config
from .normalizer import AffineNormalizer
from .policy import Pi05Policy

log = logging.getLogger(__name__)


class Pi05Backbone(Backbone):
    """π0.5 (Physical Intelligence): PaliGemma + flow-matching Gemma action expert with adaRMS time conditioning.

    Options: ``tokenizer_path`` (a SentencePiece model; needed for real checkpoints) and ``overrides`` (π0.5
    config fields applied on top of what a loaded checkpoint's config says, e.g. ``image_keys`` to map a
    LeRobot checkpoint's camera names to a task's observation keys)."""

    name = "pi05"

    def __init__(self, tokenizer_path: str | None = None, overrides: dict | None = None):
        self.tokenizer_path = tokenizer_path
        self.overrides = dict(overrides or {})
        if tokenizer_path is not None:
            self.overrides["tokenizer_path"] = str(tokenizer_path)

    # ------------------------------------------------------------------------------------------------ build
    def build(self, config: dict, *, obs_shapes: dict[str, tuple], action_dim: int) -> Pi05Policy:
        cfg = {**dict(config), **self.overrides}
        if not cfg.get("image_keys"):  # default: every (H, W, 3) observation is a camera
            cfg["image_keys"] = sorted(k for k, s in obs_shapes.items() if len(s) == 3 and s[-1] == 3)
        cfg["state_key"] = cfg.get("state_key") or "state"
        for k in cfg["image_keys"]:
            if k not in obs_shapes:
                raise ValueError(f"camera {k!r} not produced by the task (it has {sorted(obs_shapes)})")
            if len(obs_shapes[k]) != 3:
                raise ValueError(f"camera {k!r} must be an (H, W, 3) image, has shape {obs_shapes[k]}")
        state_key = cfg["state_key"]
        if state_key not in obs_shapes or len(obs_shapes[state_key]) != 1:
            raise ValueError(f"π0.5 needs a state vector under {state_key!r} (the task's observations: "
                             f"{dict(sorted((k, tuple(v)) for k, v in obs_shapes.items()))})")
        cfg["state_dim"] = int(obs_shapes[state_key][0])
        cfg["action_dim"] = int(action_dim)
        return Pi05Policy(Pi05Config.from_dict(cfg))

    # ------------------------------------------------------------------------------------------------- save
    def save(self, policy: Pi05Policy, directory: Path) -> list[str]:
        directory = Path(directory)
        directory.mkdir(parents=True, exist_ok=True)
        (directory / "config.json").write_text(json.dumps(policy.config.to_dict(), indent=2))
        state = {k: v.detach().cpu().contiguous() for k, v in policy.state_dict().items()}
        save_file(state, str(directory / "model.safetensors"), metadata={"format": "pt", "type": self.name})
        return ["config.json", "model.safetensors"]

    # ------------------------------------------------------------------------------------------------- load
    def load(self, directory: Path) -> Pi05Policy:
        """Load our own layout, a LeRobot ``pi05`` directory or an openpi PyTorch export (see
        :mod:`.checkpoint_io`); tensors are checked by name and shape before anything is assigned."""
        directory = Path(directory)
        weights = directory / "model.safetensors"
        if not weights.is_file():
            raise FileNotFoundError(f"{directory} has no model.safetensors")
        layout = io.detect_layout(io.read_keys(weights))
        raw_cfg = io.read_config(directory)
        stats = None
        if layout == io.OURS:
            if raw_cfg.get("type", self.name) != self.name:
                raise ValueError(f"{directory} holds a {raw_cfg.get('type')!r} checkpoint, not {self.name!r}")
            cfg = Pi05Config.from_dict({**raw_cfg, **self.overrides})
        elif layout == io.LEROBOT:
            cfg = io.config_from_lerobot(raw_cfg, self.overrides)
            lr = io.lerobot_stats(directory)
            if lr is not None:
                stats = (lr.get(io.LEROBOT_STATE_KEY), lr.get("action"))
        else:
            op = io.openpi_stats(directory)
            state_dim = None
            if op is not None and "state" in op:
                state_dim = int(next(iter(op["state"].values())).numel())
            cfg = io.config_from_openpi(raw_cfg, self.overrides, state_dim=state_dim)
            if op is not None:
                stats = (op.get("state"), op.get("actions"))

        with torch.device("meta"):
            policy = Pi05Policy(cfg)
        expected = {k: v.shape for k, v in policy.state_dict().items()}
        state = load_file(str(weights))
        names, unknown = None, None
        if layout != io.OURS:
            state, names, dropped, unknown = io.map_foreign_state(state, layout)
            if dropped:
                log.info("π0.5 load: ignored %d unused keys: %s", len(dropped), ", ".join(dropped))
            state.update(self._normalizer_buffers(cfg, stats, directory))
        io.check_state(expected, state, source=str(directory), layout=layout, names=names, unknown=unknown)
        for k in list(state):  # one tensor at a time, so a bf16 file never sits twice in memory as float32
            if state[k].is_floating_point():
                state[k] = state[k].to(torch.float32)
        policy.load_state_dict(state, strict=True, assign=True)
        if cfg.freeze_vision:
            policy.model.vision.requires_grad_(False)
        policy.eval()
        return policy

    @staticmethod
    def _normalizer_buffers(cfg: Pi05Config, stats, directory: Path) -> dict[str, torch.Tensor]:
        """Our normaliser buffers from a foreign checkpoint's statistics (identity where there are none)."""
        out = {}
        state_stats, action_stats = stats if stats else (None, None)
        for what, dim, mode, st in (("state", cfg.state_dim, cfg.state_normalization, state_stats),
                                    ("action", cfg.action_dim, cfg.action_normalization, action_stats)):
            norm = AffineNormalizer(dim, mode if st is not None else "identity")
            if st is not None:
                norm.set_stats(st)
            elif mode != "identity":
                log.warning("π0.5 load: no %s statistics found in %s; the %s normaliser is left as identity "
                            "(values must already be normalised)", what, directory, what)
            out[f"{what}_normalizer.offset"], out[f"{what}_normalizer.scale"] = norm.offset, norm.scale
        return out

    def default_training(self) -> dict:
        """LeRobot's π0.5 fine-tuning recipe (AdamW, peak lr 2.5e-5, betas (0.9, 0.95), weight decay 0.01,
        1000 warmup steps, batch 32) with openpi's EMA decay of 0.99."""
        return {
            "steps": 30000,
            "batch_size": 32,
            "lr": 2.5e-5,
            "weight_decay": 0.01,
            "betas": [0.9, 0.95],
            "warmup_steps": 1000,
            "ema_power": 0.75,
            "ema_max_decay": 0.99,
        }
