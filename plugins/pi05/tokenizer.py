"""Prompts and tokenizers of π0.5.

π0.5 writes the robot state into the text: the normalised state (in ``[-1, 1]``) is discretised into 256 bins
and the prompt is ``"Task: <instruction>, State: <bins>;\\nAction: "`` (openpi's ``PaligemmaTokenizer`` /
LeRobot's ``Pi05PrepareStateTokenizerProcessorStep``), tokenised with a leading BOS, right-padded to a fixed
length with a validity mask.

Two tokenizers: the PaliGemma SentencePiece model for real checkpoints (``tokenizer_path``), and a built-in
deterministic byte tokenizer for tiny models, so that nothing is ever downloaded.
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
import torch

log = logging.getLogger(__name__)

STATE_BINS = 256


def discretize_state(state: np.ndarray) -> np.ndarray:
    """Bin indices ``0..255`` of a normalised state: ``digitize(s, linspace(-1, 1, 257)[:-1]) - 1``.

    Values outside ``[-1, 1]`` are clipped first (openpi would write ``-1`` for values below -1)."""
    s = np.clip(np.asarray(state, dtype=np.float64), -1.0, 1.0)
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

    def encode(self, text: str) -> list[int]:
        return [self.bos_id] + [3 + b for b in text.encode("utf-8")]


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

    def encode(self, text: str) -> list[int]:
        return list(self._sp.encode(text, add_bos=True))


def make_tokenizer(tokenizer_path: str | None, vocab_size: int):
    """The configured tokenizer, checked against the embedding table size."""
    tok = SentencePieceTokenizer(tokenizer_path) if tokenizer_path else ByteTokenizer()
    if tok.vocab_size > vocab_size:
        raise ValueError(f"the tokenizer has {tok.vocab_size} ids but the embedding only {vocab_size} rows")
    return tok


def tokenize_prompts(tokenizer, prompts: list[str], max_length: int, device=None):
    """Token ids ``(B, max_length)`` (right-padded with the pad id) and the validity mask ``(B, max_length)``."""
    ids = torch.full((len(prompts), max_length), tokenizer.pad_id, dtype=torch.long)
    mask = torch.zeros((len(prompts), max_length), dtype=torch.bool)
    for i, p in enumerate(prompts):
        t = tokenizer.encode(p)
        if len(t) > max_length:
            log.warning("prompt of %d tokens truncated to tokenizer_max_length=%d", len(t), max_length)
            t = t[:max_length]
        ids[i, : len(t)] = torch.tensor(t, dtype=torch.long)
        mask[i, : len(t)] = True
    return ids.to(device), mask.to(device)
