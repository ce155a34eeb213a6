"""The Gemma decoder stack used twice in π0.5: PaliGemma's language model over the prefix, and the smaller action
expert over the noisy action tokens.

A layer is split in two halves, :meth:`GemmaDecoderLayer.qkv` (norm + query/key/value projections) and
:meth:`GemmaDecoderLayer.finish` (output projection, residual, norm, GeGLU MLP, residual), because in π0.5 the
attention in between runs jointly over the tokens of both stacks (:mod:`.joint`). Submodule names follow the
Hugging Face Gemma layout (``self_attn.q_proj``, ``mlp.gate_proj``, ``input_layernorm`` ...), which keeps the
mapping to LeRobot / openpi checkpoints a pure prefix rename.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from .norms import AdaptiveRMSNorm, GemmaRMSNorm, gated_residual


class GemmaAttentionProjections(nn.Module):
    """Bias-free query (``heads``), key and value (``kv_heads``) projections and the output projection."""

    def __init__(self, width: int, num_heads: int, num_kv_heads: int, head_dim: int):
        super().__init__()
        self.num_heads, self.num_kv_heads, self.head_dim = num_heads, num_kv_heads, head_dim
        self.q_proj = nn.Linear(width, num_heads * head_dim, bias=False)
        self.k_proj = nn.Linear(width, num_kv_heads * head_dim, bias=False)
        self.v_proj = nn.Linear(width, num_kv_heads * head_dim, bias=False)
        self.o_proj = nn.Linear(num_heads * head_dim, width, bias=False)

    def project(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """``x`` ``(B, L, width)`` -> ``q`` ``(B, H, L, d)``, ``k``, ``v`` ``(B, KV, L, d)``."""
        b, n, _ = x.shape
        q = self.q_proj(x).view(b, n, self.num_heads, self.head_dim).transpose(1, 2)
        k = self.k_proj(x).view(b, n, self.num_kv_heads, self.head_dim).transpose(1, 2)
        v = self.v_proj(x).view(b, n, self.num_kv_heads, self.head_dim).transpose(1, 2)
        return q, k, v


class GemmaMLP(nn.Module):
    """GeGLU feed-forward: ``down(gelu_tanh(gate(x)) * up(x))``, bias-free."""

    def __init__(self, width: int, mlp_dim: int):
        super().__init__()
        self.gate_proj = nn.Linear(width, mlp_dim, bias=False)
        self.up_proj = nn.Linear(width, mlp_dim, bias=False)
        self.down_proj = nn.Linear(mlp_dim, width, bias=False)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.down_proj(F.gelu(self.gate_proj(x), approximate="tanh") * self.up_proj(x))


class GemmaDecoderLayer(nn.Module):
    """Pre-norm Gemma block; with ``cond_dim`` its norms are adaptive (π0.5's action expert)."""

    def __init__(self, width: int, mlp_dim: int, num_heads: int, num_kv_heads: int, head_dim: int,
                 eps: float = 1e-6, cond_dim: int | None = None):
        super().__init__()
        self.self_attn = GemmaAttentionProjections(width, num_heads, num_kv_heads, head_dim)
        self.mlp = GemmaMLP(width, mlp_dim)
        if cond_dim is None:
            self.input_layernorm = GemmaRMSNorm(width, eps)
            self.post_attention_layernorm = GemmaRMSNorm(width, eps)
        else:
            self.input_layernorm = AdaptiveRMSNorm(width, cond_dim, eps)
            self.post_attention_layernorm = AdaptiveRMSNorm(width, cond_dim, eps)

    def qkv(self, h: torch.Tensor, cond: torch.Tensor | None):
        """Norm and project: ``(q, k, v, gate)`` (before RoPE)."""
        x, gate = self.input_layernorm(h, cond)
        q, k, v = self.self_attn.project(x)
        return q, k, v, gate

    def finish(self, h: torch.Tensor, attn: torch.Tensor, gate: torch.Tensor | None,
               cond: torch.Tensor | None) -> torch.Tensor:
        """Output projection of the attention result ``attn`` ``(B, L, H*d)``, then the MLP half of the block."""
        h = gated_residual(h, self.self_attn.o_proj(attn.to(self.self_attn.o_proj.weight.dtype)), gate)
        x, gate = self.post_attention_layernorm(h, cond)
        return gated_residual(h, self.mlp(x), gate)


class GemmaDecoder(nn.Module):
    """A stack of Gemma layers with its final norm, and (for PaliGemma's decoder) the token embedding.

    The embedding is looked up by the caller, which scales language embeddings by ``sqrt(width)``; the stack
    itself applies no embedding scale (image tokens enter unscaled, as in openpi).
    """

    def __init__(self, *, width: int, depth: int, mlp_dim: int, num_heads: int, num_kv_heads: int, head_dim: int,
                 vocab_size: int | None = None, eps: float = 1e-6, cond_dim: int | None = None,
                 rope_theta: float = 10000.0):
        super().__init__()
        self.width, self.head_dim, self.rope_theta = width, head_dim, rope_theta
        self.embed_tokens = nn.Embedding(vocab_size, width) if vocab_size is not None else None
        self.layers = nn.ModuleList(
            GemmaDecoderLayer(width, mlp_dim, num_heads, num_kv_heads, head_dim, eps, cond_dim) for _ in range(depth)
        )
        self.norm = GemmaRMSNorm(width, eps) if cond_dim is None else AdaptiveRMSNorm(width, cond_dim, eps)

    def embed(self, tokens: torch.Tensor) -> torch.Tensor:
        """Token embeddings scaled by ``sqrt(width)`` (Gemma's embedder)."""
        if self.embed_tokens is None:
            raise RuntimeError("this Gemma stack has no token embedding (the action expert takes embeddings)")
        emb = self.embed_tokens(tokens)
        return emb * torch.tensor(self.width ** 0.5, dtype=emb.dtype, device=emb.device)
