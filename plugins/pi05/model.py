"""The π0.5 network: PaliGemma prefix (SigLIP + projector + Gemma) and the flow-matching action expert.

Prefix: each camera image becomes ``num_patches`` SigLIP tokens projected to the Gemma width (unscaled); the
prompt tokens are embedded and scaled by ``sqrt(width)``. Suffix: the noisy action chunk, projected by
``action_in_proj`` to the expert width; the flow time enters only through the expert's adaptive RMS norms
(``time_mlp_in`` -> swish -> ``time_mlp_out`` -> swish of the sinusoidal embedding). The expert's output goes
through ``action_out_proj`` to the velocity.

Attention: the prefix is bidirectional over its valid tokens; the action tokens see the whole valid prefix and
each other; the prefix never sees the actions. Because of that, the prefix keys/values do not depend on the
actions, and sampling computes them once (:meth:`Pi05Model.prefix_cache`) for all Euler steps.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from .attention import block_attention_mask, mask_to_bias
from .config import Pi05Config
from .flow import euler_integrate, time_embedding
from .gemma import GemmaDecoder
from .joint import KVCache, joint_forward
from .norms import AdaptiveRMSNorm
from .siglip import SiglipVisionTower


class Pi05Model(nn.Module):
    """All π0.5 weights: ``vision``, ``projector``, ``llm`` (PaliGemma's Gemma), ``expert`` and the action /
    time projections; methods for the three passes (training, prefix cache, cached denoising step)."""

    def __init__(self, config: Pi05Config):
        super().__init__()
        c = self.config = config
        self.vision = SiglipVisionTower(width=c.vision_width, depth=c.vision_depth, heads=c.vision_heads,
                                        mlp_dim=c.vision_mlp_dim, image_size=c.image_size, patch_size=c.patch_size,
                                        eps=c.vision_layer_norm_eps)
        self.projector = nn.Linear(c.vision_width, c.width)
        self.llm = GemmaDecoder(width=c.width, depth=c.depth, mlp_dim=c.mlp_dim, num_heads=c.num_heads,
                                num_kv_heads=c.num_kv_heads, head_dim=c.head_dim, vocab_size=c.vocab_size,
                                eps=c.rms_norm_eps, rope_theta=c.rope_theta)
        self.expert = GemmaDecoder(width=c.expert_width, depth=c.expert_depth, mlp_dim=c.expert_mlp_dim,
                                   num_heads=c.expert_num_heads, num_kv_heads=c.expert_num_kv_heads,
                                   head_dim=c.expert_head_dim, vocab_size=None, eps=c.rms_norm_eps,
                                   cond_dim=c.expert_width, rope_theta=c.rope_theta)
        self.action_in_proj = nn.Linear(c.max_action_dim, c.expert_width)
        self.action_out_proj = nn.Linear(c.expert_width, c.max_action_dim)
        self.time_mlp_in = nn.Linear(c.expert_width, c.expert_width)
        self.time_mlp_out = nn.Linear(c.expert_width, c.expert_width)
        #: recompute the Gemma layers' activations in the backward pass (``Pi05Policy.set_gradient_checkpointing``)
        self.gradient_checkpointing = False
        self._init_weights()
        if c.freeze_vision:
            self.vision.requires_grad_(False)

    def _init_weights(self) -> None:
        """Normal(0, 0.02) weights and zero biases for training from scratch (real use loads pretrained weights)."""
        for m in self.modules():
            if isinstance(m, AdaptiveRMSNorm):
                continue
            if isinstance(m, nn.Linear):
                nn.init.normal_(m.weight, std=0.02)
                if m.bias is not None:
                    nn.init.zeros_(m.bias)
            elif isinstance(m, nn.Embedding):
                nn.init.normal_(m.weight, std=0.02)
        for m in self.modules():  # adaRMS starts closed (zero modulation and gates)
            if isinstance(m, AdaptiveRMSNorm):
                nn.init.zeros_(m.dense.weight)
                nn.init.zeros_(m.dense.bias)

    # ----------------------------------------------------------------------------------------- prefix
    def embed_images(self, pixels: torch.Tensor) -> torch.Tensor:
        """SigLIP tokens of ``(N, 3, S, S)`` images projected to the Gemma width. The tower runs without
        autograd when its parameters are frozen (editing: ``freeze_vision``); the projector is always
        differentiable."""
        tower_trains = any(p.requires_grad for p in self.vision.parameters())
        with torch.set_grad_enabled(torch.is_grad_enabled() and tower_trains):
            feats = self.vision(pixels)
        return self.projector(feats.to(self.projector.weight.dtype))

    def embed_prefix(self, images: list[torch.Tensor], image_masks: list[torch.Tensor], tokens: torch.Tensor,
                     token_mask: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Prefix embeddings ``(B, P, width)`` and validity ``(B, P)``: every camera's tokens, then the prompt.

        ``images`` are per camera ``(B, 3, S, S)`` in ``[-1, 1]``; ``image_masks`` ``(B,)`` says whether the
        camera is present (absent cameras' tokens are padding)."""
        b = tokens.shape[0]
        img_tokens = self.embed_images(torch.cat(images, dim=0)).split(b, dim=0)
        lang = self.llm.embed(tokens)
        embs = torch.cat([*img_tokens, lang.to(img_tokens[0].dtype)], dim=1)
        pads = [m[:, None].expand(b, t.shape[1]) for m, t in zip(image_masks, img_tokens)]
        return embs, torch.cat([*pads, token_mask.bool()], dim=1)

    # ----------------------------------------------------------------------------------------- suffix
    def time_condition(self, t: torch.Tensor) -> torch.Tensor:
        """adaRMS conditioning ``swish(time_mlp_out(swish(time_mlp_in(emb(t)))))`` ``(B, expert_width)``."""
        c = self.config
        emb = time_embedding(t, c.expert_width, c.min_period, c.max_period).to(self.time_mlp_in.weight.dtype)
        return F.silu(self.time_mlp_out(F.silu(self.time_mlp_in(emb))))

    def embed_suffix(self, x_t: torch.Tensor, t: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Action tokens ``(B, H, expert_width)`` and the adaRMS condition of time ``t``."""
        return self.action_in_proj(x_t.to(self.action_in_proj.weight.dtype)), self.time_condition(t)

    def _suffix_ar(self, b: int, n: int, device) -> torch.Tensor:
        ar = torch.zeros(b, n, dtype=torch.long, device=device)
        ar[:, 0] = 1
        return ar

    # ----------------------------------------------------------------------------------------- passes
    def velocity(self, prefix_embs: torch.Tensor, prefix_pad: torch.Tensor, x_t: torch.Tensor,
                 t: torch.Tensor) -> torch.Tensor:
        """The training pass: prefix and suffix together, one attention per layer. Returns ``v_t``
        ``(B, H, max_action_dim)``."""
        suffix, cond = self.embed_suffix(x_t, t)
        b, p = prefix_pad.shape
        s = suffix.shape[1]
        pad = torch.cat([prefix_pad, torch.ones(b, s, dtype=torch.bool, device=prefix_pad.device)], dim=1)
        ar = torch.cat([torch.zeros(b, p, dtype=torch.long, device=pad.device), self._suffix_ar(b, s, pad.device)], 1)
        bias = mask_to_bias(block_attention_mask(pad, ar))
        positions = torch.cumsum(pad.long(), dim=1) - 1
        (_, out), _ = joint_forward([self.llm, self.expert], [prefix_embs, suffix], [None, cond], positions, bias,
                                    checkpoint=self.gradient_checkpointing)
        return self.action_out_proj(out)

    def prefix_forward(self, prefix_embs: torch.Tensor, prefix_pad: torch.Tensor,
                       return_kv: bool = False) -> tuple[torch.Tensor, KVCache | None]:
        """The prefix alone through PaliGemma's decoder: final-norm hidden states ``(B, P, width)`` and, with
        ``return_kv``, the rotated keys/values of every layer."""
        ar = torch.zeros_like(prefix_pad, dtype=torch.long)
        bias = mask_to_bias(block_attention_mask(prefix_pad, ar))
        positions = torch.cumsum(prefix_pad.long(), dim=1) - 1
        (hidden, _), kv = joint_forward([self.llm, self.expert], [prefix_embs, None], [None, None], positions,
                                        bias, return_kv=return_kv, checkpoint=self.gradient_checkpointing)
        return hidden, kv

    def prefix_cache(self, prefix_embs: torch.Tensor, prefix_pad: torch.Tensor) -> KVCache:
        return self.prefix_forward(prefix_embs, prefix_pad, return_kv=True)[1]

    def cached_velocity(self, kv: KVCache, prefix_pad: torch.Tensor, x_t: torch.Tensor,
                        t: torch.Tensor) -> torch.Tensor:
        """One denoising evaluation that runs only the expert, attending to the cached prefix keys/values."""
        suffix, cond = self.embed_suffix(x_t, t)
        b, p = prefix_pad.shape
        s = suffix.shape[1]
        suffix_pad = torch.ones(b, s, dtype=torch.bool, device=prefix_pad.device)
        allowed = torch.cat([prefix_pad[:, None, :].expand(b, s, p),
                             block_attention_mask(suffix_pad, self._suffix_ar(b, s, suffix_pad.device))], dim=2)
        positions = prefix_pad.long().sum(-1, keepdim=True) + torch.cumsum(suffix_pad.long(), dim=1) - 1
        (_, out), _ = joint_forward([self.llm, self.expert], [None, suffix], [None, cond], positions,
                                    mask_to_bias(allowed), past_kv=kv)
        return self.action_out_proj(out)

    def sample(self, prefix_embs: torch.Tensor, prefix_pad: torch.Tensor, noise: torch.Tensor,
               num_steps: int, use_cache: bool = True) -> torch.Tensor:
        """Euler integration from ``noise`` (t = 1) to actions (t = 0). With ``use_cache`` the prefix runs once
        and every step reuses its keys/values; without, every step recomputes the full joint pass."""
        if use_cache:
            kv = self.prefix_cache(prefix_embs, prefix_pad)
            return euler_integrate(lambda x, t: self.cached_velocity(kv, prefix_pad, x, t), noise, num_steps)
        return euler_integrate(lambda x, t: self.velocity(prefix_embs, prefix_pad, x, t), noise, num_steps)
