"""Finding and reading the normalisation statistics of foreign π0.5 checkpoints (nothing here reads weights).

Where they live:

* openpi: ``assets/<asset_id>/norm_stats.json``, where the asset id is often a Hugging Face repo id with a slash
  (``pi05_libero``: ``assets/physical-intelligence/libero/norm_stats.json``), so it is searched at any depth
  under ``assets/``, plus a top-level ``norm_stats.json``. The file is ``{"norm_stats": {"state": {...},
  "actions": {...}}}`` with ``mean`` / ``std`` / ``q01`` / ``q99`` lists.
* LeRobot: the ``state_file`` of the ``normalizer_processor`` step named in ``policy_preprocessor.json``
  (normally ``policy_preprocessor_step_<i>_normalizer_processor.safetensors``); without that JSON, files of
  that name at the top level or at any depth under ``assets/``. Keys are ``<feature>.<stat>``.

More than one candidate is refused with the list unless the backbone option ``norm_stats`` names one (a file,
a directory holding ``norm_stats.json``, or an openpi asset id such as ``physical-intelligence/libero``).
"""

from __future__ import annotations

import json
from pathlib import Path

import torch
from safetensors import safe_open

LEROBOT_STATS_GLOB = "policy_preprocessor_step_*_normalizer_processor.safetensors"
LEROBOT_PIPELINE = "policy_preprocessor.json"
OPENPI_STATS_NAME = "norm_stats.json"


class StatsError(ValueError):
    """Statistics that cannot be chosen or read; the message lists what was found and the option to use."""


# ------------------------------------------------------------------------------------------------ candidates
def openpi_candidates(directory: Path) -> list[Path]:
    """Every ``norm_stats.json`` at any depth under ``assets/``, then a top-level one."""
    directory = Path(directory)
    found = sorted((directory / "assets").glob(f"**/{OPENPI_STATS_NAME}")) if (directory / "assets").is_dir() else []
    top = directory / OPENPI_STATS_NAME
    return found + ([top] if top.is_file() else [])


def lerobot_pipeline(directory: Path) -> dict:
    """The parsed ``policy_preprocessor.json`` (``{}`` when absent or unreadable)."""
    path = Path(directory) / LEROBOT_PIPELINE
    if not path.is_file():
        return {}
    try:
        return json.loads(path.read_text())
    except (OSError, json.JSONDecodeError):
        return {}


def pipeline_step(pipeline: dict, registry_name: str) -> dict | None:
    """The first step of a LeRobot processor pipeline with that ``registry_name``."""
    for step in pipeline.get("steps") or []:
        if step.get("registry_name") == registry_name:
            return step
    return None


def lerobot_candidates(directory: Path, pipeline: dict | None = None) -> list[Path]:
    """The normaliser file the preprocessor pipeline names, else every file of that name (top level, assets/)."""
    directory = Path(directory)
    step = pipeline_step(pipeline if pipeline is not None else lerobot_pipeline(directory), "normalizer_processor")
    if step and step.get("state_file") and (directory / step["state_file"]).is_file():
        return [directory / step["state_file"]]
    found = sorted(directory.glob(LEROBOT_STATS_GLOB))
    if (directory / "assets").is_dir():
        found += sorted((directory / "assets").glob(f"**/{LEROBOT_STATS_GLOB}"))
    return found


def resolve_option(directory: Path, option: str, file_name: str | None) -> Path:
    """The statistics file an explicit ``norm_stats`` option names: a path (absolute, or relative to the
    checkpoint or its ``assets/``), or a directory holding ``file_name``."""
    directory = Path(directory)
    tried = [Path(option), directory / option, directory / "assets" / option]
    for p in tried:
        if p.is_file():
            return p
        if file_name and p.is_dir() and (p / file_name).is_file():
            return p / file_name
    raise StatsError(f"norm_stats option {option!r}: no statistics file at " + ", ".join(str(p) for p in tried))


def choose(candidates: list[Path], directory: Path, option: str | None, file_name: str | None) -> Path | None:
    """The one statistics file to use: the option's, the only candidate, or none; several are refused."""
    if option:
        return resolve_option(directory, option, file_name)
    if len(candidates) > 1:
        rel = [str(_relative(p, directory)) for p in candidates]
        raise StatsError(f"{directory} holds {len(candidates)} sets of normalisation statistics: {', '.join(rel)}. "
                         "Name the one the checkpoint was trained with in the backbone option norm_stats, e.g. "
                         f"policy: {{backbone: pi05, options: {{norm_stats: {rel[0]}}}}}")
    return candidates[0] if candidates else None


def _relative(path: Path, directory: Path) -> Path:
    try:
        return Path(path).relative_to(directory)
    except ValueError:
        return Path(path)


# ------------------------------------------------------------------------------------------------ reading
def read_openpi(path: Path) -> dict[str, dict[str, torch.Tensor]]:
    """``{"state"|"actions": {stat: tensor}}`` of an openpi ``norm_stats.json``."""
    try:
        raw = json.loads(Path(path).read_text())
    except (OSError, json.JSONDecodeError) as e:
        raise StatsError(f"cannot read openpi statistics {path}: {e}") from e
    raw = raw.get("norm_stats", raw)
    return {feat: {k: torch.tensor(v, dtype=torch.float32) for k, v in stats.items() if v is not None}
            for feat, stats in raw.items() if isinstance(stats, dict)}


def read_lerobot(path: Path) -> dict[str, dict[str, torch.Tensor]]:
    """``{feature: {stat: tensor}}`` of a LeRobot normaliser state file."""
    out: dict[str, dict[str, torch.Tensor]] = {}
    with safe_open(str(path), framework="pt") as f:
        for key in f.keys():
            feature, _, stat = key.rpartition(".")
            out.setdefault(feature, {})[stat] = f.get_tensor(key)
    return out


def stats_dim(stats: dict[str, torch.Tensor] | None) -> int | None:
    """The vector size the statistics describe (their first statistic's length)."""
    if not stats:
        return None
    for name in ("mean", "q01", "min", "std", "q99", "max", "q10", "q90"):
        if name in stats:
            return int(stats[name].numel())
    return int(next(iter(stats.values())).numel())
