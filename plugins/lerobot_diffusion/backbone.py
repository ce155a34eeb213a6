"""The ``lerobot_diffusion`` backbone: LeRobot Diffusion Policy checkpoints (LeRobot 0.3 and 0.4 layouts) loaded,
edited with MoRE and written back in LeRobot's layout.

Options (``policy.options`` of a spec): ``observation_keys`` maps LeRobot's input features to the task's
observation keys (default: ``observation.`` cut); ``norm_stats`` names the statistics file when a checkpoint holds
several. The edited checkpoint is ``config.json`` (LeRobot's, as loaded) + ``model.safetensors`` (LeRobot's key
names, the base's dtypes) + the base's processor files as they were, so LeRobot's ``from_pretrained`` takes it.
"""

from __future__ import annotations

import json
from pathlib import Path

from safetensors.torch import load_file, save_file

from more_framework.plugin_api import Backbone

from . import checkpoint_io as io
from .config import LeRobotConfigError, LeRobotDiffusionConfig
from .inspect import weight_problems
from .policy import LeRobotDiffusionPolicy


class LeRobotDiffusionBackbone(Backbone):
    """LeRobot's ``diffusion`` policy: image (ResNet + spatial softmax) and state condition, 1-D UNet, DDPM/DDIM."""

    name = "lerobot_diffusion"

    def __init__(self, observation_keys: dict | None = None, norm_stats: str | None = None):
        self.observation_keys = dict(observation_keys or {})
        self.norm_stats = norm_stats

    def _config(self, directory: Path) -> LeRobotDiffusionConfig:
        directory = Path(directory)
        file = directory / "config.json"
        if not file.is_file():
            raise ValueError(f"{directory}: no config.json (not a LeRobot checkpoint directory)")
        keys = self.observation_keys
        saved = directory / io.OPTIONS_FILE
        if not keys and saved.is_file():  # an edited checkpoint remembers the mapping it was edited with
            keys = json.loads(saved.read_text()).get("observation_keys", {})
        try:
            return LeRobotDiffusionConfig.from_lerobot(json.loads(file.read_text()), keys)
        except LeRobotConfigError as e:
            raise ValueError(f"{directory}: {e}") from None

    def build(self, config: dict, *, obs_shapes: dict[str, tuple], action_dim: int):
        raise NotImplementedError("lerobot_diffusion loads LeRobot checkpoints; train a new one with LeRobot (or "
                                  "with the diffusion_policy backbone)")

    def load(self, directory: Path) -> LeRobotDiffusionPolicy:
        directory = Path(directory)
        cfg = self._config(directory)
        policy = LeRobotDiffusionPolicy(cfg)
        weights = directory / io.WEIGHTS
        if not weights.is_file():
            raise ValueError(f"{directory}: no {io.WEIGHTS}")
        raw = load_file(str(weights))
        state = {io.our_key(k): v for k, v in raw.items() if io.our_key(k) is not None}
        problems = weight_problems({k: tuple(v.shape) for k, v in raw.items()},
                                   {k: tuple(v.shape) for k, v in policy.state_dict().items()})
        if problems:
            raise ValueError(f"{directory}: {problems[0]}")
        policy.load_state_dict({k: v.float() for k, v in state.items()})
        features = [*cfg.input_features, "action"]
        stats = io.processor_stats(directory, self.norm_stats) or io.legacy_stats(raw, features)
        missing_stats = [f for f in features if f not in stats and cfg_mode(cfg, directory, f) != "IDENTITY"]
        if missing_stats:
            raise ValueError(f"{directory}: no normalisation statistics for {missing_stats} (neither a preprocessor "
                             "normaliser file nor LeRobot < 0.4 buffers in model.safetensors)")
        policy.set_statistics(stats, io.norm_map(cfg.lerobot, directory))
        policy.side_files = io.side_files(directory)
        policy.legacy_buffers = {k: v for k, v in raw.items() if k.startswith(io.LEGACY_PREFIXES)}
        policy.eval()
        return policy

    def save(self, policy: LeRobotDiffusionPolicy, directory: Path) -> list[str]:
        directory = Path(directory)
        directory.mkdir(parents=True, exist_ok=True)
        (directory / "config.json").write_text(json.dumps(policy.config.to_dict(), indent=4))
        state = {io.lerobot_key(k): v.detach().cpu().contiguous() for k, v in policy.state_dict().items()}
        state.update({k: v.contiguous() for k, v in getattr(policy, "legacy_buffers", {}).items()})
        save_file(state, str(directory / io.WEIGHTS), metadata={"format": "pt"})
        written = ["config.json", io.WEIGHTS]
        for name, data in getattr(policy, "side_files", {}).items():
            (directory / name).write_bytes(data)
            written.append(name)
        (directory / io.OPTIONS_FILE).write_text(json.dumps({"observation_keys": policy.config.observation_keys},
                                                            indent=1))
        return [*written, io.OPTIONS_FILE]

    export_formats = ("lerobot",)

    def export(self, policy: LeRobotDiffusionPolicy, source: Path, directory: Path, fmt: str, **options) -> list[str]:
        """``lerobot``: the entry is LeRobot's layout already; its LeRobot files, without ours."""
        from .export import export_lerobot_diffusion

        if options:
            raise ValueError(f"unknown export options {sorted(options)}; lerobot_diffusion takes none")
        return export_lerobot_diffusion(source, directory)

    @staticmethod
    def claims_checkpoint(directory: Path) -> bool:
        """A LeRobot ``diffusion`` checkpoint (its config's ``type``, LeRobot's UNet names in the header)."""
        from .inspect import is_lerobot_diffusion

        return is_lerobot_diffusion(directory)

    def inspect(self, directory: Path, *, device: str = "cuda", dtype: str = "float32", batch_size: int = 32,
                gradient_checkpointing: bool = False):
        """Describe a checkpoint without reading its weights (:func:`.inspect.inspect_lerobot_diffusion`)."""
        from .inspect import inspect_lerobot_diffusion

        return inspect_lerobot_diffusion(directory, observation_keys=self.observation_keys,
                                         norm_stats=self.norm_stats, device=device, dtype=dtype)

    def checkpoint_dtypes(self, directory: Path) -> dict[str, str]:
        return {io.our_key(k): v for k, v in super().checkpoint_dtypes(directory).items() if io.our_key(k)}

    def check_against_task(self, directory: Path, obs_shapes: dict[str, tuple], action_dim: int) -> list[str]:
        try:
            cfg = self._config(directory)
        except ValueError as e:
            return [str(e)]
        problems = []
        for feature, key in cfg.observation_keys.items():
            if feature not in cfg.input_features:
                continue
            want = cfg.shape(feature)
            if key not in obs_shapes:
                problems.append(f"input feature {feature!r} is read from the task's observation {key!r}, which the task "
                                f"does not have (it has {sorted(obs_shapes)}); map it in policy.options."
                                "observation_keys")
                continue
            got = tuple(obs_shapes[key])
            if feature in cfg.cameras:
                got = (got[-1], *got[:-1]) if len(got) == 3 else got  # the task's HWC as LeRobot's CHW
            if got != want:
                problems.append(f"input feature {feature!r} is {list(want)}, the task's {key!r} is "
                                f"{list(obs_shapes[key])}")
        if cfg.action_dim != action_dim:
            problems.append(f"the checkpoint's actions have {cfg.action_dim} dimensions, the task's {action_dim}")
        return problems


def cfg_mode(cfg: LeRobotDiffusionConfig, directory: Path, feature: str) -> str:
    kind = "ACTION" if feature == "action" else str(cfg.input_features[feature].get("type", "")).upper()
    return io.norm_map(cfg.lerobot, directory).get(kind, "IDENTITY")


__all__ = ["LeRobotDiffusionBackbone"]
