"""DynaGuide for the Diffusion Policy backbone: guided DDIM sampling.

At every DDIM step the noise prediction is shifted by ``-sqrt(1 - abar_t) * scale * grad_a G`` (classifier
guidance); the step is repeated ``iterations`` times, re-noising the result back to the step's noise level in
between (the stochastic self-recurrence the authors use), so guidance acts several times per step. The DDIM update
uses the noise implied by the clipped x0 (``use_clipped_model_output``): with the plain update, strong guidance
saturates the clip and the step's direction term pushes the sample the other way."""

from __future__ import annotations

import copy

import torch

from more_framework.plugin_api import GuidedPolicy, SamplerGuidance


class DynaGuidePolicy(GuidedPolicy):
    """A Diffusion Policy sampled with DynaGuide guidance (same inputs and outputs as the base policy)."""

    @torch.no_grad()
    def sample_actions(self, obs, generator=None):
        b = self.base
        cond = b.condition(obs)
        x = self.draw_noise((cond.shape[0], b.horizon, b.config.action_dim), generator, cond.device)
        sched = copy.copy(b.inference_scheduler)
        sched.set_timesteps(b.config.num_inference_steps)
        abar = b.alphas_cumprod
        ts = list(sched.timesteps)
        for i, t in enumerate(ts):
            t_prev = ts[i + 1] if i + 1 < len(ts) else None
            for k in range(self.iterations):
                eps = b.model(x, t, cond)
                eps = eps - (1 - abar[t]).sqrt() * self.scale * self.guidance_grad(cond, x)
                x_prev = sched.step(eps, t, x, generator=generator, use_clipped_model_output=True).prev_sample
                if k + 1 < self.iterations:
                    # re-noise from the previous level back to t (self-recurrence), then guide again
                    a_prev = abar[t_prev] if t_prev is not None else torch.tensor(1.0)
                    ratio = abar[t] / a_prev
                    x = ratio.sqrt() * x_prev + (1 - ratio).sqrt() * self.draw_noise(x.shape, generator, x.device)
                else:
                    x = x_prev
        return b.action_normalizer.unnormalize(x)

    @torch.no_grad()
    def predict_action_chunk(self, obs, generator=None):
        a = self.sample_actions(obs, generator=generator)
        s = self.n_obs_steps - 1
        return a[:, s:s + self.n_action_steps]


class DDIMGuidance(SamplerGuidance):
    """DynaGuide on Diffusion Policy: guided DDIM sampling.

    ``c_t`` is the policy's own observation encoding, actions are noised by its DDPM forward process, the final
    state is the normalised observation vector."""

    backbone = "diffusion_policy"

    def condition(self, base, obs):
        return base.condition(obs)

    def clean_actions(self, base, action):
        return base.action_normalizer.normalize(action)

    def noised(self, base, x0, generator):
        t = torch.randint(0, base.config.num_train_timesteps, (x0.shape[0],), generator=generator)
        return base.noise_scheduler.add_noise(x0, torch.randn(x0.shape, generator=generator), t)

    def final_state(self, base, obs):
        return base.obs_normalizer.normalize(base.obs_vector(obs)[:, -1])

    def steer(self, base, dynamics, pos, neg, scale, alpha, iterations):
        return DynaGuidePolicy(base, dynamics, pos, neg, scale, alpha, iterations)
