"""The ``pi05`` backbone plugin: build, save and load π0.5 policies, and their fine-tuning recipe."""

from __future__ import annotations

import json
from pathlib import Path

import torch
from safetensors.torch import load_file, save_file

from more_framework.plugin_api import Backbone, InspectError, read_weights_header

from . import checkpoint_io as io
from .config import Pi05Config
from .loading import plan_load, require_tokenizer, resolve_tokenizer, show_notices
from .policy import TRAINABLE_GROUPS, Pi05Policy


class Pi05Backbone(Backbone):
    """π0.5 (Physical Intelligence): PaliGemma + flow-matching Gemma action expert with adaRMS time conditioning.

    Options: ``tokenizer_path`` (a SentencePiece model; needed for real checkpoints, whose 257k vocabulary the
    byte tokenizer cannot index), ``overrides`` (π0.5 config fields applied on top of what a loaded checkpoint's
    config says, e.g. ``image_keys`` to map a LeRobot checkpoint's camera names to a task's observation keys) and
    ``norm_stats`` (which statistics file of a foreign checkpoint to use when it holds several: a path, relative
    to the checkpoint or its ``assets/``, or an openpi asset id such as ``physical-intelligence/libero``) and
    ``allow_missing_cameras`` (a camera of the checkpoint that the task does not have is fed as a masked black
    image, as LeRobot does, instead of being a spec error)."""

    name = "pi05"
    trainable_groups = TRAINABLE_GROUPS
    supports_gradient_checkpointing = True

    def __init__(self, tokenizer_path: str | None = None, overrides: dict | None = None,
                 norm_stats: str | None = None, allow_missing_cameras: bool = False):
        self.tokenizer_path = tokenizer_path
        self.norm_stats = norm_stats
        self.allow_missing_cameras = bool(allow_missing_cameras)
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
        :mod:`.checkpoint_io`); tensors are checked by name and shape before anything is assigned.

        Foreign layouts are planned first (:func:`.loading.plan_load`: config, statistics, tokenizer, from the
        small files only), so a checkpoint that cannot be used as it was trained is refused before its weights
        are read; what had to be assumed is printed as notices."""
        directory = Path(directory)
        weights = directory / "model.safetensors"
        if not weights.is_file():
            raise FileNotFoundError(f"{directory} has no model.safetensors")
        layout = io.detect_layout(io.read_keys(weights))
        if layout == io.OURS:
            raw_cfg = io.read_config(directory)
            if raw_cfg.get("type", self.name) != self.name:
                raise ValueError(f"{directory} holds a {raw_cfg.get('type')!r} checkpoint, not {self.name!r}")
            cfg, notices = Pi05Config.from_dict({**raw_cfg, **self.overrides}), []
            resolve_tokenizer(cfg, directory, notices)  # acts only where the vocabulary needs a file and none is set
            show_notices(notices, str(directory))
            return self._assign(cfg, weights, layout)
        plan = plan_load(directory, overrides=self.overrides, norm_stats=self.norm_stats)
        show_notices(plan.notices, str(directory))
        require_tokenizer(plan)
        buffers = {}
        for what, use in plan.normalizers.items():
            buffers[f"{what}_normalizer.offset"], buffers[f"{what}_normalizer.scale"] = use.offset, use.scale
        return self._assign(plan.config, weights, layout, buffers)

    @staticmethod
    def _assign(cfg: Pi05Config, weights: Path, layout: str, buffers: dict | None = None) -> Pi05Policy:
        """Build on the meta device, read and rename the tensors, check them, assign them as float32."""
        with torch.device("meta"):
            policy = Pi05Policy(cfg)
        expected = {k: v.shape for k, v in policy.state_dict().items()}
        state = load_file(str(weights))
        names, unknown = None, None
        if layout != io.OURS:
            state, names, dropped, unknown = io.map_foreign_state(state, layout)
            if dropped:
                show_notices([f"ignored {len(dropped)} keys π0.5 never reads: {', '.join(sorted(dropped))}"],
                             str(weights.parent))
            state.update(buffers or {})
        io.check_state(expected, state, source=str(weights.parent), layout=layout, names=names, unknown=unknown)
        for k in list(state):  # one tensor at a time, so a bf16 file never sits twice in memory as float32
            if state[k].is_floating_point():
                state[k] = state[k].to(torch.float32)
        policy.load_state_dict(state, strict=True, assign=True)
        if cfg.freeze_vision:
            policy.model.vision.requires_grad_(False)
        policy.eval()
        return policy

    # ----------------------------------------------------------------------------------------------- export
    export_formats = ("lerobot", "openpi")

    def export(self, policy: Pi05Policy, source: Path, directory: Path, fmt: str, **options) -> list[str]:
        """``lerobot``: LeRobot 0.4's ``pi05`` directory; ``openpi``: openpi's PyTorch checkpoint (see
        :mod:`.export`). Options: ``dtype`` (``float32`` / ``bfloat16``; default: bfloat16 when the entry stores
        bfloat16 weights) and, for openpi, ``asset_id`` (where its statistics go, ``assets/<asset_id>/``)."""
        from .export import ExportError, option_problems, write_lerobot, write_openpi

        problems = option_problems(fmt, options)
        if problems:
            raise ExportError(problems[0])
        dtype = options.get("dtype") or self._stored_dtype(source)
        if fmt == "openpi":
            return write_openpi(policy, Path(directory), dtype, options.get("asset_id") or "more/edited")
        return write_lerobot(policy, Path(directory), dtype)

    def check_export(self, source: Path, fmt: str, options: dict[str, str]) -> list[str]:
        """Options and what LeRobot / openpi cannot build, from the entry's ``config.json`` (before the weights of
        a real-size π0.5 are loaded, which takes a minute)."""
        from .export import export_problems

        raw = io.read_config(Path(source))
        return export_problems(Pi05Config.from_dict({**raw, **self.overrides}), fmt, options)

    def _stored_dtype(self, source: Path) -> str:
        """bfloat16 when most of the entry's weights are stored so, else float32."""
        dtypes = list(self.checkpoint_dtypes(Path(source)).values())
        return "bfloat16" if dtypes and sum(d == "BF16" for d in dtypes) > len(dtypes) / 2 else "float32"

    # ---------------------------------------------------------------------------------------------- inspect
    @staticmethod
    def claims_checkpoint(directory: Path) -> bool:
        """Whether ``directory`` holds π0.5 weights in any layout this backbone reads (header only)."""
        try:
            return io.detect_layout(read_weights_header(directory)[0]) in (io.OURS, io.LEROBOT, io.OPENPI)
        except (io.CheckpointError, InspectError, OSError, ValueError):
            return False

    def inspect(self, directory: Path, *, device: str = "cuda", dtype: str = "float32", batch_size: int = 32,
                gradient_checkpointing: bool = False):
        """Describe a checkpoint without allocating its weights (:func:`.inspect.inspect_pi05`)."""
        from .inspect import inspect_pi05

        return inspect_pi05(directory, overrides=self.overrides, norm_stats=self.norm_stats, device=device,
                            dtype=dtype, batch_size=batch_size, gradient_checkpointing=gradient_checkpointing)

    def check_against_task(self, directory: Path, obs_shapes: dict[str, tuple], action_dim: int) -> list[str]:
        """Cameras, state and action sizes, tokenizer and statistics of the checkpoint against the task, and what
        the loader would refuse, from its small files and headers (:func:`.inspect.check_against_task`)."""
        from .inspect import check_against_task

        return check_against_task(directory, obs_shapes, action_dim, overrides=self.overrides,
                                  norm_stats=self.norm_stats, allow_missing_cameras=self.allow_missing_cameras)

    def checkpoint_dtypes(self, directory: Path) -> dict[str, str]:
        """Every tensor's dtype in the file, under the policy's names (foreign layouts renamed)."""
        from .inspect import checkpoint_dtypes

        return checkpoint_dtypes(directory)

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
