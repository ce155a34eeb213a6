"""The ``dynaguide`` baseline: inference-time steering of a Diffusion Policy with a learned dynamics model
(Du et al., DynaGuide).

* A dynamics model ``h(c_t, a) -> predicted final state of the episode`` (normalised observation space) is trained on
  the editing data. Its action input is noised at a random diffusion step most of the time (the authors'
  noisy-action augmentation), so that it gives useful gradients on the noisy actions met during sampling.
* Guidance metric: ``G(a) = logsumexp_i(-||h - g+_i|| / alpha) - logsumexp_j(-||h - g-_j|| / alpha)`` over the final
  states of desired-mode (``g+``) and undesired-mode (``g-``) episodes.
* Sampling: at every DDIM step the noise prediction is shifted by ``-sqrt(1 - abar_t) * scale * grad_a G``
  (classifier guidance); the step is repeated ``iterations`` times, re-noising the result back to the step's noise
  level in between (the stochastic self-recurrence the authors use), so guidance acts several times per step.
  The DDIM update uses the noise implied by the clipped x0 (``use_clipped_model_output``): with the plain update,
  strong guidance saturates the clip and the step's direction term pushes the sample the other way.

The result is a *steered* policy: a wrapper whose ``predict_action_chunk`` runs this guided sampler, so it costs
several times the base policy's inference (the paper measures 8.47x on Push-Wall); it is not published to the zoo.
"""

from __future__ import annotations

import copy
import time

import torch
from torch import nn

from more_framework.plugin_api.interfaces import EditMethod, MethodContext, MethodOutput, Policy
from more_framework.progress import progress_bar


class DynamicsModel(nn.Module):
    """MLP ``(condition, flattened action chunk) -> final observation`` (normalised)."""

    def __init__(self, cond_dim: int, action_numel: int, out_dim: int, hidden: int = 256, layers: int = 3):
        super().__init__()
        dims = [cond_dim + action_numel] + [hidden] * layers
        mods = []
        for a, b in zip(dims[:-1], dims[1:]):
            mods += [nn.Linear(a, b), nn.LayerNorm(b), nn.SiLU()]
        mods.append(nn.Linear(dims[-1], out_dim))
        self.net = nn.Sequential(*mods)

    def forward(self, cond: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        return self.net(torch.cat([cond, action.flatten(1)], dim=-1))


def guidance_metric(pred: torch.Tensor, pos: torch.Tensor, neg: torch.Tensor | None, alpha: float) -> torch.Tensor:
    """Per-sample ``logsumexp(-d(pred, pos)/alpha) - logsumexp(-d(pred, neg)/alpha)`` (Euclidean distances)."""
    g = torch.logsumexp(-torch.cdist(pred, pos) / alpha, dim=1)
    if neg is not None and len(neg):
        g = g - torch.logsumexp(-torch.cdist(pred, neg) / alpha, dim=1)
    return g


class DynaGuidePolicy(Policy):
    """A Diffusion Policy sampled with DynaGuide guidance (same inputs and outputs as the base policy)."""

    def __init__(self, base, dynamics: DynamicsModel, pos: torch.Tensor, neg: torch.Tensor | None,
                 scale: float, alpha: float, iterations: int):
        super().__init__()
        self.base = base
        self.dynamics = dynamics
        self.register_buffer("pos", pos)
        self.register_buffer("neg", neg if neg is not None else torch.zeros(0, pos.shape[1]))
        self.scale, self.alpha, self.iterations = scale, alpha, iterations
        self.config = base.config

    n_obs_steps = property(lambda self: self.base.n_obs_steps)
    horizon = property(lambda self: self.base.horizon)
    n_action_steps = property(lambda self: self.base.n_action_steps)

    def bc_loss(self, batch, generator=None):
        return self.base.bc_loss(batch, generator=generator)

    def editable_parameters(self):
        return []

    def guidance_grad(self, cond: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
        with torch.enable_grad():
            x = x.detach().requires_grad_(True)
            g = guidance_metric(self.dynamics(cond, x), self.pos, self.neg, self.alpha)
            (grad,) = torch.autograd.grad(g.sum(), x)
        return grad

    @torch.no_grad()
    def sample_actions(self, obs, generator=None):
        b = self.base
        cond = b.condition(obs)
        x = torch.randn((cond.shape[0], b.horizon, b.config.action_dim), generator=generator, device=cond.device)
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
                    x = ratio.sqrt() * x_prev + (1 - ratio).sqrt() * torch.randn(x.shape, generator=generator)
                else:
                    x = x_prev
        return b.action_normalizer.unnormalize(x)

    @torch.no_grad()
    def predict_action_chunk(self, obs, generator=None):
        a = self.sample_actions(obs, generator=generator)
        s = self.n_obs_steps - 1
        return a[:, s:s + self.n_action_steps]


class DynaGuideMethod(EditMethod):
    """Inference-time guidance of DDIM sampling by a learned final-state dynamics model (steered, not edited)."""

    name = "dynaguide"
    kind = "steered"
    supported_backbones = ("diffusion_policy",)

    def __init__(self, train_steps: int = 3000, lr: float = 1e-3, batch_size: int = 256, hidden: int = 256,
                 layers: int = 3, clean_fraction: float = 0.2, alpha: float = 1.0, scale: float = 1.0,
                 iterations: int = 4, max_examples: int | None = None):
        self.train_steps, self.lr, self.batch_size = train_steps, lr, batch_size
        self.hidden, self.layers, self.clean_fraction = hidden, layers, clean_fraction
        self.alpha, self.scale, self.iterations, self.max_examples = alpha, scale, iterations, max_examples
        self._models: dict[int, tuple] = {}

    # ------------------------------------------------------------------------------------------- dynamics
    def _final_states(self, ctx: MethodContext, episodes: list[int]) -> torch.Tensor:
        base = ctx.base
        finals = []
        for i in episodes:
            e = ctx.data.episodes[i]
            obs = {k: torch.as_tensor(v[-1:]).unsqueeze(0) for k, v in e.observations.items()}
            finals.append(base.obs_normalizer.normalize(base.obs_vector(obs)[:, -1]))
        return torch.cat(finals)

    def _targets(self, ctx: MethodContext, windows) -> torch.Tensor:
        finals = self._final_states(ctx, list(range(len(ctx.data.episodes))))
        return finals[windows.episode]

    def _noisy(self, base, x0: torch.Tensor, gen: torch.Generator) -> torch.Tensor:
        b = x0.shape[0]
        t = torch.randint(0, base.config.num_train_timesteps, (b,), generator=gen)
        xt = base.noise_scheduler.add_noise(x0, torch.randn(x0.shape, generator=gen), t)
        clean = torch.rand(b, generator=gen) < self.clean_fraction
        return torch.where(clean.view(-1, 1, 1), x0, xt)

    def prepare(self, ctx: MethodContext, seed: int) -> dict:
        base = ctx.base
        torch.manual_seed(seed)
        gen = torch.Generator().manual_seed(seed)
        tr, va = ctx.data.train, ctx.data.val
        with torch.no_grad():
            c_tr = base.condition(tr.obs)
            a_tr = base.action_normalizer.normalize(tr.action)
            y_tr = self._targets(ctx, tr)
            c_va = base.condition(va.obs)
            a_va = base.action_normalizer.normalize(va.action)
            y_va = self._targets(ctx, va)
        model = DynamicsModel(c_tr.shape[1], a_tr[0].numel(), y_tr.shape[1], self.hidden, self.layers)
        opt = torch.optim.AdamW(model.parameters(), lr=self.lr)
        vgen = torch.Generator().manual_seed(seed + 1)
        a_va_noisy = self._noisy(base, a_va, vgen)
        best = (float("inf"), None)
        t0 = time.time()
        with progress_bar(total=self.train_steps, description=f"DynaGuide dynamics model (seed {seed})") as bar:
            for step in range(1, self.train_steps + 1):
                idx = torch.randint(0, len(a_tr), (self.batch_size,), generator=gen)
                pred = model(c_tr[idx], self._noisy(base, a_tr[idx], gen))
                loss = ((pred - y_tr[idx]) ** 2).mean()
                opt.zero_grad(set_to_none=True)
                loss.backward()
                opt.step()
                bar.advance(1)
                if step % 100 == 0 or step == self.train_steps:
                    with torch.no_grad():
                        vl = float(((model(c_va, a_va_noisy) - y_va) ** 2).mean())
                    if vl < best[0]:
                        best = (vl, copy.deepcopy(model.state_dict()))
        model.load_state_dict(best[1])
        model.eval()
        for p in model.parameters():
            p.requires_grad_(False)
        self._models[seed] = model
        return {"dynamics_val_mse": best[0], "dynamics_train_s": time.time() - t0}

    def apply(self, ctx: MethodContext, target: tuple[str, ...], seed: int) -> MethodOutput:
        t0 = time.time()
        train_eps = ctx.data.train_episodes
        des = [i for i in train_eps if ctx.data.labels[i] in target]
        und = [i for i in train_eps if ctx.data.labels[i] not in target]
        if self.max_examples:
            des, und = des[: self.max_examples], und[: self.max_examples]
        pos = self._final_states(ctx, des)
        neg = self._final_states(ctx, und) if und else None
        policy = DynaGuidePolicy(ctx.base, self._models[seed], pos, neg, self.scale, self.alpha, self.iterations)
        policy.eval()
        return MethodOutput(policy, {"positives": len(des), "negatives": len(und), "scale": self.scale,
                                     "alpha": self.alpha, "iterations": self.iterations}, time.time() - t0)
