"""Language instructions as observation arrays.

Observations are dicts of arrays so that episodes, windows and batches stay plain tensors. A task with a
language instruction puts it under the key ``"instruction"`` as UTF-8 bytes, zero-padded to a fixed length
(uint8); a language-conditioned backbone decodes it and tokenizes it itself.
"""

from __future__ import annotations

import numpy as np

INSTRUCTION_BYTES = 128


def encode_instruction(text: str, length: int = INSTRUCTION_BYTES) -> np.ndarray:
    b = text.encode("utf-8")
    if len(b) > length:
        raise ValueError(f"instruction longer than {length} bytes: {text!r}")
    out = np.zeros(length, dtype=np.uint8)
    out[: len(b)] = np.frombuffer(b, dtype=np.uint8)
    return out


def decode_instruction(arr) -> str:
    a = np.asarray(arr, dtype=np.uint8).reshape(-1)
    nz = np.nonzero(a)[0]
    return bytes(a[: nz[-1] + 1]).decode("utf-8") if len(nz) else ""
