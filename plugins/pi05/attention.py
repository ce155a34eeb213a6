"""Attention with grouped key/value heads, and the block attention masks of π0.5.

Masks follow big_vision's rule: every token has a padding flag and an "autoregressive" flag; token ``i`` may
attend to valid token ``j`` when ``cumsum(ar)[j] <= cumsum(ar)[i]``. With ``ar = 0`` for the whole prefix and
``ar = [1, 0, 0, ...]`` for the action tokens, the prefix (images + prompt) attends bidirectionally within
itself, the action tokens attend to the prefix and to each other, and the prefix never sees the actions.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

#: additive bias of a forbidden query/key pair (openpi's value); finite, so a fully masked row stays finite
MASK_VALUE = -2.3819763e38


def block_attention_mask(pad_mask: torch.Tensor, ar_mask: torch.Tensor) -> torch.Tensor:
    """Boolean ``(B, N, N)``: may query ``i`` attend to key ``j``? (big_vision's ``make_attn_mask``)."""
    if pad_mask.ndim != 2 or ar_mask.ndim != 2:
        raise ValueError("pad_mask and ar_mask must be (B, N)")
    cum = torch.cumsum(ar_mask.long(), dim=1)
    causal = cum[:, None, :] <= cum[:, :, None]
    valid = pad_mask[:, None, :] & pad_mask[:, :, None]
    return causal & valid


def mask_to_bias(allowed: torch.Tensor, dtype: torch.dtype = torch.float32) -> torch.Tensor:
    """Boolean ``(B, N, M)`` -> additive bias ``(B, 1, N, M)`` (0 where allowed, :data:`MASK_VALUE` elsewhere)."""
    zero = torch.zeros((), dtype=dtype, device=allowed.device)
    neg = torch.full((), MASK_VALUE, dtype=dtype, device=allowed.device)
    return torch.where(allowed[:, None], zero, neg)


def grouped_attention(q: torch.Tensor, k: torch.Tensor, v: torch.Tensor, bias: torch.Tensor) -> torch.Tensor:
    """``softmax(q k^T / sqrt(d) + bias) v`` with ``H`` query heads sharing ``KV`` key/value heads.

    ``q`` ``(B, H, N, d)``, ``k`` / ``v`` ``(B, KV, M, d)``, ``bias`` ``(B, 1, N, M)``; query head ``h`` uses
    key/value head ``h // (H / KV)``. Returns ``(B, N, H * d)``.
    """
    b, h, n, d = q.shape
    kv = k.shape[1]
    if h % kv:
        raise ValueError(f"{h} query heads cannot share {kv} key/value heads")
    if kv != h:
        k = k.repeat_interleave(h // kv, dim=1)
        v = v.repeat_interleave(h // kv, dim=1)
    if bias.dtype != q.dtype:  # float16 cannot hold MASK_VALUE: its most negative finite value instead
        bias = bias.clamp(min=torch.finfo(q.dtype).min).to(q.dtype)
    out = F.scaled_dot_product_attention(q, k, v, attn_mask=bias, scale=d ** -0.5)
    return out.transpose(1, 2).reshape(b, n, h * d)
