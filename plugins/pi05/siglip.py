"""The SigLIP vision tower of PaliGemma (So400m/14 for π0.5), without the attention-pooling head.

Patch embedding (a stride-``patch`` convolution), learned position embeddings, a pre-LayerNorm transformer
encoder (multi-head attention with biases, GELU-tanh MLP) and a final ``post_layernorm``. Names follow the Hugging
Face ``SiglipVisionTransformer`` (``embeddings.patch_embedding``, ``encoder.layers.N.layer_norm1``,
``self_attn.out_proj``, ``mlp.fc1`` ...). Input: images ``(B, 3, S, S)`` in ``[-1, 1]``; output: one token per
patch ``(B, (S / patch)^2, width)`` in row-major patch order.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
import torch.utils.checkpoint
from torch import nn


class SiglipEmbeddings(nn.Module):
    def __init__(self, width: int, image_size: int, patch_size: int):
        super().__init__()
        self.patch_embedding = nn.Conv2d(3, width, kernel_size=patch_size, stride=patch_size)
        self.position_embedding = nn.Embedding((image_size // patch_size) ** 2, width)

    def forward(self, pixels: torch.Tensor) -> torch.Tensor:
        x = self.patch_embedding(pixels.to(self.patch_embedding.weight.dtype))
        x = x.flatten(2).transpose(1, 2)
        return x + self.position_embedding.weight[None]


class SiglipAttention(nn.Module):
    """Standard multi-head self-attention with biased projections (no mask: all patches see each other)."""

    def __init__(self, width: int, heads: int):
        super().__init__()
        self.heads, self.head_dim = heads, width // heads
        self.q_proj = nn.Linear(width, width)
        self.k_proj = nn.Linear(width, width)
        self.v_proj = nn.Linear(width, width)
        self.out_proj = nn.Linear(width, width)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        b, n, w = x.shape

        def split(t):
            return t.view(b, n, self.heads, self.head_dim).transpose(1, 2)

        q, k, v = split(self.q_proj(x)), split(self.k_proj(x)), split(self.v_proj(x))
        out = F.scaled_dot_product_attention(q, k, v, scale=self.head_dim ** -0.5)
        return self.out_proj(out.transpose(1, 2).reshape(b, n, w))


class SiglipMLP(nn.Module):
    def __init__(self, width: int, mlp_dim: int):
        super().__init__()
        self.fc1 = nn.Linear(width, mlp_dim)
        self.fc2 = nn.Linear(mlp_dim, width)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.fc2(F.gelu(self.fc1(x), approximate="tanh"))


class SiglipEncoderLayer(nn.Module):
    def __init__(self, width: int, heads: int, mlp_dim: int, eps: float):
        super().__init__()
        self.layer_norm1 = nn.LayerNorm(width, eps=eps)
        self.self_attn = SiglipAttention(width, heads)
        self.layer_norm2 = nn.LayerNorm(width, eps=eps)
        self.mlp = SiglipMLP(width, mlp_dim)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = x + self.self_attn(self.layer_norm1(x))
        return x + self.mlp(self.layer_norm2(x))


class SiglipEncoder(nn.Module):
    def __init__(self, width: int, depth: int, heads: int, mlp_dim: int, eps: float):
        super().__init__()
        self.layers = nn.ModuleList(SiglipEncoderLayer(width, heads, mlp_dim, eps) for _ in range(depth))
        #: recompute each layer's activations in the backward pass (when the tower trains)
        self.gradient_checkpointing = False

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        recompute = self.gradient_checkpointing and torch.is_grad_enabled()
        for layer in self.layers:
            x = torch.utils.checkpoint.checkpoint(layer, x, use_reentrant=False) if recompute else layer(x)
        return x


class SiglipVisionTower(nn.Module):
    """Images ``(B, 3, S, S)`` in ``[-1, 1]`` -> patch tokens ``(B, num_patches, width)``."""

    def __init__(self, *, width: int, depth: int, heads: int, mlp_dim: int, image_size: int, patch_size: int,
                 eps: float = 1e-6):
        super().__init__()
        self.image_size = image_size
        self.embeddings = SiglipEmbeddings(width, image_size, patch_size)
        self.encoder = SiglipEncoder(width, depth, heads, mlp_dim, eps)
        self.post_layernorm = nn.LayerNorm(width, eps=eps)

    def forward(self, pixels: torch.Tensor) -> torch.Tensor:
        if pixels.shape[-2:] != (self.image_size, self.image_size):
            raise ValueError(f"SigLIP expects {self.image_size}x{self.image_size} images, got {tuple(pixels.shape)}")
        return self.post_layernorm(self.encoder(self.embeddings(pixels)))
