"""π0.5's mixture of two transformers: one attention per layer over the tokens of both Gemma stacks.

Stream 0 is the prefix (image + prompt tokens) run through PaliGemma's layers, stream 1 the action tokens run
through the expert's layers. In every layer each stream normalises and projects its own tokens with its own
weights; the queries, keys and values of the active streams are concatenated along the sequence and attend
together under one mask; each stream then applies its own output projection and MLP to its slice.

The same routine serves the three uses: the training pass (both streams), the prefix pass that fills the
key/value cache (stream 0 only, ``return_kv``) and the denoising steps (stream 1 only, ``past_kv`` holds the
prefix keys/values of every layer, already rotated).
"""

from __future__ import annotations

import torch
import torch.utils.checkpoint

from .attention import grouped_attention
from .gemma import GemmaDecoder
from .rope import apply_rope, rope_cos_sin

KVCache = list[tuple[torch.Tensor, torch.Tensor]]


def joint_layer(decoders: list[GemmaDecoder], active: list[int], layer_idx: int, hidden: tuple[torch.Tensor, ...],
                conds: list[torch.Tensor | None], cos: torch.Tensor, sin: torch.Tensor, bias: torch.Tensor,
                past_kv: KVCache | None = None):
    """One layer of the joint stack over the active streams' hidden states ``hidden`` (in ``active`` order).
    Returns ``(new hidden states, keys, values)``, the keys/values rotated and preceded by the past ones."""
    qs, ks, vs, gates = [], [], [], {}
    for h, i in zip(hidden, active):
        q, k, v, gates[i] = decoders[i].layers[layer_idx].qkv(h, conds[i])
        qs.append(q), ks.append(k), vs.append(v)
    q, k, v = torch.cat(qs, dim=2), torch.cat(ks, dim=2), torch.cat(vs, dim=2)
    q, k = apply_rope(q, cos, sin), apply_rope(k, cos, sin)
    if past_kv is not None:
        pk, pv = past_kv[layer_idx]
        k, v = torch.cat([pk.to(k.dtype), k], dim=2), torch.cat([pv.to(v.dtype), v], dim=2)
    attn = grouped_attention(q, k, v, bias)
    out, start = [], 0
    for h, i in zip(hidden, active):
        n = h.shape[1]
        out.append(decoders[i].layers[layer_idx].finish(h, attn[:, start:start + n], gates[i], conds[i]))
        start += n
    return tuple(out), k, v


def joint_forward(decoders: list[GemmaDecoder], streams: list[torch.Tensor | None],
                  conds: list[torch.Tensor | None], positions: torch.Tensor, bias: torch.Tensor,
                  past_kv: KVCache | None = None, return_kv: bool = False, checkpoint: bool = False):
    """Run the layers of ``decoders`` over the active ``streams`` (``None`` = absent).

    ``positions`` ``(B, N)`` are the RoPE positions of the concatenated active tokens; ``bias`` ``(B, 1, N, P + N)``
    the additive attention mask over ``past_kv`` (length ``P``, 0 when absent) followed by the active tokens.
    Returns ``(outputs, kv)``: per stream the final-norm hidden states (``None`` where inactive), and when
    ``return_kv`` the per-layer keys/values (past included) for later cached steps. With ``checkpoint`` (and
    gradients on, no keys/values returned) every layer's activations are recomputed in the backward pass instead
    of being kept: the same values and gradients, a fraction of the memory.
    """
    active = [i for i, s in enumerate(streams) if s is not None]
    if not active:
        raise ValueError("no active stream")
    depth = len(decoders[active[0]].layers)
    head_dim, theta = decoders[0].head_dim, decoders[0].rope_theta
    cos, sin = rope_cos_sin(positions, head_dim, theta)
    hidden = tuple(streams[i] for i in active)
    recompute = checkpoint and torch.is_grad_enabled() and not return_kv
    kv_out: KVCache = []
    for layer_idx in range(depth):
        if recompute:
            def run(*h, _layer=layer_idx):
                return joint_layer(decoders, active, _layer, h, conds, cos, sin, bias, past_kv)[0]

            hidden = torch.utils.checkpoint.checkpoint(run, *hidden, use_reentrant=False)
        else:
            hidden, k, v = joint_layer(decoders, active, layer_idx, hidden, conds, cos, sin, bias, past_kv)
            if return_kv:
                kv_out.append((k, v))
    outputs: list[torch.Tensor | None] = [None] * len(streams)
    for h, i in zip(hidden, active):
        outputs[i] = decoders[i].norm(h, conds[i])[0]
    return outputs, (kv_out if return_kv else None)
