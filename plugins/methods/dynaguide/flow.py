"""DynaGuide for the π0.5 backbone: guided Euler integration of the flow-matching action expert.

DynaGuide is defined for DDIM; this is its counterpart on π0.5's path ``x_t = t noise + (1 - t) a`` (t from 1 to
0 in ``num_inference_steps`` Euler steps). At every step the predicted velocity is shifted by ``-t * scale *
grad_a G``, the path's noise level ``t`` playing the part of DDIM's ``sqrt(1 - abar_t)`` (guidance fades out as the
chunk becomes clean), and the step is repeated ``iterations`` times, re-noising from level ``s = t - dt`` back to
``t`` in between (``x_t = r x_s + sqrt(t^2 - r^2 s^2) z`` with ``r = (1 - t) / (1 - s)``), as the DDIM sampler
does. The dynamics model is conditioned on PaliGemma's mean prefix feature, which the sampler's one prefix pass
(the one that fills the key/value cache) yields at no extra cost; it sees the real action dimensions only."""

from __future__ import annotations

import torch

from more_framework.plugin_api import GuidedPolicy, SamplerGuidance


def _mean_feature(hidden: torch.Tensor, pad: torch.Tensor) -> torch.Tensor:
    w = pad.to(hidden.dtype)[..., None]
    return (hidden * w).sum(1) / w.sum(1).clamp_min(1.0)


class FlowDynaGuidePolicy(GuidedPolicy):
    """A π0.5 policy sampled with DynaGuide guidance (same inputs and outputs as the base policy)."""

    @torch.no_grad()
    def sample_actions(self, obs, generator=None, noise: torch.Tensor | None = None):
        b, c = self.base, self.base.config
        embs, pad = b.encode_observation(obs)
        hidden, kv = b.model.prefix_forward(embs, pad, return_kv=True)
        cond = _mean_feature(hidden, pad)
        if noise is None:
            noise = self.draw_noise((embs.shape[0], c.chunk_size, c.max_action_dim), generator, embs.device)
        x = noise.to(embs.device).float()
        a, n = c.action_dim, c.num_inference_steps
        dt = 1.0 / n
        for step in range(n):
            t, s = 1.0 - step * dt, max(1.0 - (step + 1) * dt, 0.0)
            tt = torch.full((x.shape[0],), t, dtype=torch.float32, device=x.device)
            for k in range(self.iterations):
                v = b.model.cached_velocity(kv, pad, x, tt).float()
                grad = self.guidance_grad(cond, x[..., :a])
                v[..., :a] -= t * self.scale * grad
                x_s = x - dt * v
                if k + 1 < self.iterations:
                    r = (1.0 - t) / (1.0 - s)
                    z = self.draw_noise(x.shape, generator, x.device)
                    x = r * x_s + (t * t - r * r * s * s) ** 0.5 * z
                else:
                    x = x_s
        return b.action_normalizer.unnormalize(x[..., :a])

    @torch.no_grad()
    def predict_action_chunk(self, obs, generator=None):
        return self.sample_actions(obs, generator=generator)[:, : self.n_action_steps]


class FlowGuidance(SamplerGuidance):
    """DynaGuide on π0.5: guided Euler (flow-matching) sampling.

    ``c_t`` is the mean prefix feature, actions (real dimensions, normalised) are noised along the flow path at
    ``t ~ U(0, 1)``, the final state is the normalised proprioceptive state."""

    backbone = "pi05"

    def condition(self, base, obs):
        return base.prefix_features(obs)

    def clean_actions(self, base, action):
        return base.normalized_actions(action)[..., : base.config.action_dim]

    def noised(self, base, x0, generator):
        t = torch.rand(x0.shape[0], generator=generator).to(x0.device)[:, None, None]
        return t * torch.randn(x0.shape, generator=generator).to(x0.device) + (1 - t) * x0

    def final_state(self, base, obs):
        state = obs[base.config.state_key][:, -1].float().to(base.device)
        return base.state_normalizer.normalize(state)

    def steer(self, base, dynamics, pos, neg, scale, alpha, iterations):
        return FlowDynaGuidePolicy(base, dynamics, pos, neg, scale, alpha, iterations)
