"""Reading and writing LeRobot Diffusion Policy checkpoints: key names, normalisation statistics, side files.

Key names: LeRobot's ``diffusion.unet.*`` is our UNet (``model.*``), whose residual blocks name their two
convolutions ``blocks.0`` / ``blocks.1`` where LeRobot has ``conv1`` / ``conv2``; ``diffusion.rgb_encoder.*`` is
``rgb_encoder.*`` with the same names. Nothing else differs.

Statistics: LeRobot >= 0.4 keeps them in the preprocessor's normaliser state file (``policy_preprocessor.json``
names it; read with the π0.5 backbone's helpers, which handle the same files); earlier releases kept them as
``normalize_inputs`` / ``normalize_targets`` / ``unnormalize_outputs`` buffers inside ``model.safetensors``
(``buffer_<feature with dots as underscores>.<stat>``). Either way the checkpoint's files other than the weights are
kept byte for byte and written back beside the edited weights, so the edited directory is still a LeRobot
checkpoint.
"""

from __future__ import annotations

import re
from pathlib import Path

import torch

from more_plugins.pi05 import stats as lerobot_files

#: in the order their statistics are taken: the actions are unnormalised with ``unnormalize_outputs``
LEGACY_PREFIXES = ("normalize_inputs.", "unnormalize_outputs.", "normalize_targets.")
WEIGHTS = "model.safetensors"
#: side files of ours in a checkpoint directory (LeRobot ignores them)
OPTIONS_FILE = "more_backbone.json"

_TO_OURS = [(re.compile(r"^diffusion\.unet\."), "model."), (re.compile(r"^diffusion\.rgb_encoder\."), "rgb_encoder.")]
_BLOCKS_TO_OURS = [(re.compile(r"\.conv1\.block\."), ".blocks.0.block."), (re.compile(r"\.conv2\.block\."),
                                                                          ".blocks.1.block.")]


def our_key(key: str) -> str | None:
    """Our state-dict name of a LeRobot weight (``None``: not a weight of the model, e.g. a legacy buffer)."""
    for pat, rep in _TO_OURS:
        if pat.match(key):
            out = pat.sub(rep, key)
            if out.startswith("model."):
                for p, r in _BLOCKS_TO_OURS:
                    out = p.sub(r, out)
            return out
    return None


def lerobot_key(key: str) -> str:
    """LeRobot's name of one of our weights (the inverse of :func:`our_key`)."""
    if key.startswith("model."):
        key = key.replace(".blocks.0.block.", ".conv1.block.").replace(".blocks.1.block.", ".conv2.block.")
        return "diffusion.unet." + key[len("model."):]
    if key.startswith("rgb_encoder."):
        return "diffusion." + key
    raise KeyError(f"{key!r} is not a weight of a LeRobot Diffusion Policy")


def legacy_buffers(names, features: list[str]) -> dict[str, dict[str, str]]:
    """``{feature: {stat: weight name}}``: the normalisation buffers among the weight names of a LeRobot < 0.4
    ``model.safetensors`` (``normalize_inputs.buffer_observation_state.mean``, ...); where several prefixes hold a
    feature, the first of :data:`LEGACY_PREFIXES` wins."""
    flat = {f.replace(".", "_"): f for f in features}
    out: dict[str, dict[str, str]] = {}
    for prefix in LEGACY_PREFIXES:
        for key in names:
            if not key.startswith(prefix):
                continue
            buffer, _, stat = key.partition(".buffer_")[2].rpartition(".")
            if buffer in flat:
                out.setdefault(flat[buffer], {}).setdefault(stat, key)
    return out


def legacy_stats(state: dict[str, torch.Tensor], features: list[str]) -> dict[str, dict[str, torch.Tensor]]:
    """``{feature: {stat: tensor}}`` from the normalisation buffers of a LeRobot < 0.4 ``model.safetensors``."""
    return {f: {stat: state[key] for stat, key in stats.items()}
            for f, stats in legacy_buffers(state, features).items()}


def processor_stats(directory: Path, option: str | None = None) -> dict[str, dict[str, torch.Tensor]] | None:
    """The preprocessor's statistics (LeRobot >= 0.4), or ``None`` when the checkpoint has no processor files."""
    path = lerobot_files.choose(lerobot_files.lerobot_candidates(directory), Path(directory), option, None)
    return lerobot_files.read_lerobot(path) if path is not None else None


def norm_map(cfg: dict, directory: Path) -> dict[str, str]:
    """Feature type -> LeRobot normalisation mode, as trained: the preprocessor's normaliser step if saved, else
    the config's ``normalization_mapping``."""
    step = lerobot_files.pipeline_step(lerobot_files.lerobot_pipeline(directory), "normalizer_processor")
    mapping = (step or {}).get("config", {}).get("norm_map") or cfg.get("normalization_mapping") or {}
    return {str(k).upper(): str(v).upper().removeprefix("NORMALIZATIONMODE.") for k, v in mapping.items()}


def side_files(directory: Path) -> dict[str, bytes]:
    """Every file of the checkpoint but its weights and config (processors, READMEs), to be written back as read."""
    directory = Path(directory)
    skip = {WEIGHTS, "config.json", "MANIFEST.json", "provenance.json", OPTIONS_FILE}
    return {p.name: p.read_bytes() for p in sorted(directory.iterdir()) if p.is_file() and p.name not in skip}
