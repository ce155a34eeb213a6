"""What loading a π0.5 checkpoint directory will do, worked out before any weight is read.

:func:`plan_load` reads only the safetensors header, ``config.json``, the statistics files and (LeRobot)
``policy_preprocessor.json``, and returns a :class:`LoadPlan`: the layout, the :class:`Pi05Config` the weights
will be checked against, the normaliser buffers computed from the statistics with the source's own formula,
the tokenizer to use, and the notices (what had to be assumed). :meth:`.backbone.Pi05Backbone.load` then reads
the weights; :mod:`.inspect` only describes the plan. Both therefore say the same thing about a checkpoint.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import torch
from rich.markup import escape

from more_framework.plugin_api import TensorInfo, console, read_weights_header

from . import checkpoint_io as io
from . import stats as st
from .config import Pi05Config
from .normalizer import NormalizationError, foreign_affine
from .tokenizer import TokenizerRequiredError, needs_tokenizer_file, tokenizer_required_message

#: tokenizer files looked for beside the weights when the vocabulary needs one and none was given
TOKENIZER_FILES = ("paligemma_tokenizer.model", "tokenizer.model")


def show_notices(notices: list[str], source: str) -> None:
    """Print loader notices where a user sees them (the framework's console on stderr, never a logger)."""
    for n in notices:
        console.print(f"[yellow]π0.5 load[/yellow] ({escape(source)}): {escape(n)}", highlight=False, soft_wrap=True)


@dataclass
class StatsUse:
    """The statistics one normaliser gets: the file, the mode, and the buffers (identity when missing)."""

    path: Path | None
    mode: str
    offset: torch.Tensor
    scale: torch.Tensor


@dataclass
class LoadPlan:
    """Everything about a checkpoint that does not need its weights (see the module docstring)."""

    directory: Path
    layout: str
    files: list[Path]
    header: dict[str, TensorInfo]
    raw_config: dict
    config: Pi05Config
    #: ``{"state"|"action": StatsUse}`` for foreign layouts (ours keeps its buffers in the weights)
    normalizers: dict[str, StatsUse] = field(default_factory=dict)
    #: where the tokenizer comes from ("byte", a path, or "" when one is needed and missing)
    tokenizer: str = ""
    notices: list[str] = field(default_factory=list)

    @property
    def tokenizer_missing(self) -> bool:
        return needs_tokenizer_file(self.config.tokenizer_path, self.config.vocab_size)


# ------------------------------------------------------------------------------------------------ pieces
def _find_tokenizer(directory: Path) -> Path | None:
    """A SentencePiece file shipped beside the weights (top level first, then anywhere under ``assets/``)."""
    for name in TOKENIZER_FILES:
        if (directory / name).is_file():
            return directory / name
    if (directory / "assets").is_dir():
        for name in TOKENIZER_FILES:
            found = sorted((directory / "assets").glob(f"**/{name}"))
            if found:
                return found[0]
    return None


def resolve_tokenizer(cfg: Pi05Config, directory: Path, notices: list[str]) -> str:
    """Use a tokenizer file found beside the weights when the vocabulary needs one and none was given."""
    if needs_tokenizer_file(cfg.tokenizer_path, cfg.vocab_size):
        found = _find_tokenizer(directory)
        if found is None:
            return ""
        cfg.tokenizer_path = str(found)
        notices.append(f"tokenizer: using {found} (found beside the weights)")
    return cfg.tokenizer_path or "byte"


def _foreign_stats(directory: Path, layout: str, option: str | None):
    """``(state_stats, action_stats, path, pipeline)`` of a foreign checkpoint (``None`` where missing)."""
    if layout == io.LEROBOT:
        pipeline = st.lerobot_pipeline(directory)
        path = st.choose(st.lerobot_candidates(directory, pipeline), directory, option, None)
        raw = st.read_lerobot(path) if path else {}
        return raw.get(io.LEROBOT_STATE_KEY), raw.get("action"), path, pipeline
    path = st.choose(st.openpi_candidates(directory), directory, option, st.OPENPI_STATS_NAME)
    raw = st.read_openpi(path) if path else {}
    return raw.get("state"), raw.get("actions"), path, {}


def _lerobot_eps(pipeline: dict) -> float | None:
    step = st.pipeline_step(pipeline, "normalizer_processor")
    eps = ((step or {}).get("config") or {}).get("eps")
    return None if eps is None else float(eps)


def _normalizers(cfg: Pi05Config, layout: str, stats: tuple, path: Path | None, eps: float | None,
                 notices: list[str]) -> dict[str, StatsUse]:
    """Normaliser buffers from the statistics with the source's exact formula; identity where there are none
    (with a notice when the model reads the feature: the state only through the prompt)."""
    out = {}
    source = "lerobot" if layout == io.LEROBOT else "openpi"
    for what, dim, mode, s in (("state", cfg.state_dim, cfg.state_normalization, stats[0]),
                               ("action", cfg.action_dim, cfg.action_normalization, stats[1])):
        if s is None or mode == "identity":
            used = what == "action" or cfg.discrete_state_input
            if s is None and mode != "identity" and used:
                notices.append(f"no {what} statistics found: the {what} normaliser is left as identity (values "
                               "must already be normalised); name a file with the backbone option norm_stats")
            out[what] = StatsUse(None, "identity", torch.zeros(dim), torch.ones(dim))
            continue
        src_mode = mode.upper() if source == "lerobot" else mode
        try:
            offset, scale = foreign_affine(source, src_mode, s, dim, what=f"{what} statistics of {path}", eps=eps)
        except NormalizationError as e:
            raise io.CheckpointError(str(e)) from None
        out[what] = StatsUse(path, mode, offset, scale)
    return out


# ------------------------------------------------------------------------------------------------ plan
def plan_load(directory: str | Path, *, overrides: dict | None = None, norm_stats: str | None = None) -> LoadPlan:
    """The :class:`LoadPlan` of a checkpoint directory (ours, LeRobot's or openpi's), reading no weights.

    Raises :class:`~.checkpoint_io.CheckpointError` (or :class:`~.stats.StatsError`) when the checkpoint
    cannot be loaded as it was trained; a missing tokenizer is left for the caller (``plan.tokenizer_missing``)."""
    directory = Path(directory)
    header, meta, files = read_weights_header(directory)
    layout = io.detect_layout(header)
    raw = io.read_config(directory)
    notices: list[str] = []
    overrides = dict(overrides or {})
    if layout == io.OURS:
        if raw.get("type", "pi05") != "pi05":
            raise ValueError(f"{directory} holds a {raw.get('type')!r} checkpoint, not 'pi05'")
        cfg = Pi05Config.from_dict({**raw, **overrides})
        tok = resolve_tokenizer(cfg, directory, notices)
        return LoadPlan(directory, layout, files, header, raw, cfg, tokenizer=tok, notices=notices)
    s_state, s_action, path, pipeline = _foreign_stats(directory, layout, norm_stats)
    dims = (st.stats_dim(s_state), st.stats_dim(s_action))
    if layout == io.LEROBOT:
        cfg = io.config_from_lerobot(raw, overrides, stats_dims=dims, pipeline=pipeline, notices=notices)
    else:
        shapes = {k: v.shape for k, v in header.items()}
        cfg = io.config_from_openpi(raw, overrides, stats_dims=dims, weight_shapes=shapes, notices=notices,
                                    asset_id=_asset_id(directory, path))
    tok = resolve_tokenizer(cfg, directory, notices)
    norms = _normalizers(cfg, layout, (s_state, s_action), path, _lerobot_eps(pipeline), notices)
    return LoadPlan(directory, layout, files, header, raw, cfg, norms, tok, notices)


def _asset_id(directory: Path, stats_path) -> str | None:
    """openpi's asset id of the statistics file (``assets/<id>/norm_stats.json`` -> ``<id>``), if it lies there."""
    if stats_path is None:
        return None
    try:
        return Path(stats_path).resolve().parent.relative_to((directory / "assets").resolve()).as_posix()
    except ValueError:
        return None


def require_tokenizer(plan: LoadPlan) -> None:
    """Raise :class:`TokenizerRequiredError` (saying how to give one) when the plan's vocabulary needs a file."""
    if plan.tokenizer_missing:
        raise TokenizerRequiredError(tokenizer_required_message(plan.config.vocab_size, str(plan.directory)))
