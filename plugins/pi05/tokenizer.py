"""Prompts and tokenizers of π0.5.

π0.5 writes the robot state into the text: the normalised state (in ``[-1, 1]``) is discretised into 256 bins
and the prompt is ``"Task: <instruction>, State: <bins>;\\nAction: "`` (openpi's ``PaligemmaTokenizer`` /
LeRobot's ``Pi05PrepareStateTokenizerProcessorStep``), tokenised with a leading BOS, right-padded to a fixed
length with a validity mask.

With ``discrete_state_input=False`` (openpi's ``pi05_libero``) the prompt is openpi's state-free format: the
cleaned instruction with BOS, then ``"\\n"`` tokenised on its own (:func:`prompt_token_ids`).

Two tokenizers: the PaliGemma SentencePiece model for real checkpoints (``tokenizer_path``), and a built-in
deterministic byte tokenizer for tiny models, so that nothing is ever downloaded. The byte tokenizer is never
a silent stand-in for a real vocabulary: :func:`make_tokenizer` refuses an embedding larger than its 259 ids
unless it is asked for by name (``tokenizer_path: "byte"``).
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
import torch

from .config import BYTE_TOKENIZER

log = logging.getLogger(__name__)

STATE_BINS = 256


def discretize_state(state: np.ndarray, clip: bool = True) -> np.ndarray:
    """Bin indices of a normalised state: ``digitize(s, linspace(-1, 1, 257)[:-1]) - 1``, openpi's and LeRobot's
    rule, which gives ``0..255`` inside ``[-1, 1]``, ``255`` above it and ``-1`` below it; ``clip`` (the recipe
    of the checkpoints this framework trains, ``Pi05Config.state_bins_clip``) puts values below -1 in bin 0."""
    s = np.asarray(state, dtype=np.float64)
    if clip:
        s = np.clip(s, -1.0, 1.0)
    return np.digitize(s, bins=np.linspace(-1, 1, STATE_BINS + 1)[:-1]) - 1


def clean_instruction(text: str) -> str:
    """openpi's cleaning: strip, underscores and newlines to spaces."""
    return text.strip().replace("_", " ").replace("\n", " ")


def pi05_prompt(instruction: str, state_bins) -> str:
    """The π0.5 text prompt with the discretised state."""
    state_str = " ".join(str(int(b)) for b in state_bins)
    return f"Task: {clean_instruction(instruction)}, State: {state_str};\nAction: "


class ByteTokenizer:
    """Deterministic byte-level tokenizer: ``0`` pad, ``1`` BOS, ``2`` EOS, ``3 + b`` for UTF-8 byte ``b``."""

    pad_id, bos_id, eos_id = 0, 1, 2
    vocab_size = 3 + 256

    def encode(self, text: str, add_bos: bool = True) -> list[int]:
        return [self.bos_id] * add_bos + [3 + b for b in text.encode("utf-8")]


class SentencePieceTokenizer:
    """A SentencePiece model (the PaliGemma tokenizer: pad 0, BOS 2); ``encode`` prepends BOS."""

    def __init__(self, path: str | Path):
        try:
            import sentencepiece
        except ImportError as e:  # pragma: no cover - depends on the environment
            raise ImportError("tokenizer_path needs the 'sentencepiece' package (pip install sentencepiece)") from e
        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"SentencePiece model not found: {path}")
        self._sp = sentencepiece.SentencePieceProcessor(model_file=str(path))
        self.vocab_size = int(self._sp.get_piece_size())
        self.bos_id = int(self._sp.bos_id())
        self.pad_id = max(int(self._sp.pad_id()), 0)

    def encode(self, text: str, add_bos: bool = True) -> list[int]:
        return list(self._sp.encode(text, add_bos=add_bos))


class TokenizerRequiredError(ValueError):
    """A vocabulary that only a real tokenizer file can index, and no file was given."""


def tokenizer_required_message(vocab_size: int, where: str = "") -> str:
    """What to do when a checkpoint's vocabulary needs a SentencePiece file (shared by the loader and inspect)."""
    src = f" of {where}" if where else ""
    return (f"the π0.5 model{src} has a {vocab_size}-entry vocabulary but no tokenizer file was given: the built-in "
            f"byte tokenizer knows {ByteTokenizer.vocab_size} ids and would feed the model meaningless tokens. "
            "Give the PaliGemma SentencePiece model (paligemma_tokenizer.model: gs://big_vision/"
            "paligemma_tokenizer.model, or tokenizer.model of the google/paligemma-3b-pt-224 repository) with the "
            "backbone option tokenizer_path, e.g. in the spec: policy: {backbone: pi05, options: {tokenizer_path: "
            "/path/to/paligemma_tokenizer.model}}, or put it beside the weights as paligemma_tokenizer.model "
            f"(tokenizer_path: {BYTE_TOKENIZER!r} forces the byte tokenizer)")


def needs_tokenizer_file(tokenizer_path: str | None, vocab_size: int) -> bool:
    """Whether ``vocab_size`` is too large for the implicit byte tokenizer and no tokenizer is configured."""
    return tokenizer_path is None and vocab_size > ByteTokenizer.vocab_size


def make_tokenizer(tokenizer_path: str | None, vocab_size: int):
    """The configured tokenizer, checked against the embedding table size.

    ``None`` gives the byte tokenizer only for a byte-sized vocabulary (<= 259 ids): a larger embedding was
    trained with a real tokenizer, and bytes would index it meaninglessly (:class:`TokenizerRequiredError`)."""
    if needs_tokenizer_file(tokenizer_path, vocab_size):
        raise TokenizerRequiredError(tokenizer_required_message(vocab_size))
    if tokenizer_path is None or tokenizer_path == BYTE_TOKENIZER:
        tok = ByteTokenizer()
    else:
        tok = SentencePieceTokenizer(tokenizer_path)
    if tok.vocab_size > vocab_size:
        raise ValueError(f"the tokenizer has {tok.vocab_size} ids but the embedding only {vocab_size} rows")
    return tok


def prompt_token_ids(tokenizer, instruction: str, state_bins=None) -> list[int]:
    """Token ids of one prompt: π0.5's ``"Task: ..., State: ...;\\nAction: "`` with BOS when ``state_bins`` is
    given; otherwise openpi's state-free format (``discrete_state_input=False``), the cleaned instruction with
    BOS followed by the separately tokenised ``"\\n"`` (``PaligemmaTokenizer.tokenize(prompt, state=None)``)."""
    if state_bins is not None:
        return tokenizer.encode(pi05_prompt(instruction, state_bins))
    return tokenizer.encode(clean_instruction(instruction)) + tokenizer.encode("\n", add_bos=False)


def tokenize_prompts(tokenizer, prompts: list[str], max_length: int, device=None):
    """Token ids ``(B, max_length)`` (right-padded with the pad id) and the validity mask ``(B, max_length)``."""
    return pad_token_ids(tokenizer, [tokenizer.encode(p) for p in prompts], max_length, device)


def pad_token_ids(tokenizer, token_lists: list[list[int]], max_length: int, device=None):
    """Right-pad (or truncate, with a warning) token id lists to ``(B, max_length)`` ids and validity mask."""
    ids = torch.full((len(token_lists), max_length), tokenizer.pad_id, dtype=torch.long)
    mask = torch.zeros((len(token_lists), max_length), dtype=torch.bool)
    for i, t in enumerate(token_lists):
        if len(t) > max_length:
            log.warning("prompt of %d tokens truncated to tokenizer_max_length=%d", len(t), max_length)
            t = t[:max_length]
        ids[i, : len(t)] = torch.tensor(t, dtype=torch.long)
        mask[i, : len(t)] = True
    return ids.to(device), mask.to(device)
