"""The ``dynaguide`` method plugin: inference-time steering by a learned dynamics model (Du et al., DynaGuide).

* A dynamics model ``h(c_t, a) -> predicted final state of the episode`` (the backbone's normalised state) is
  trained on the editing data. Its action input is noised at a random level of the backbone's forward process most
  of the time (the authors' noisy-action augmentation), so that it gives useful gradients on the noisy actions met
  during sampling.
* Guidance metric: ``G(a) = logsumexp_i(-||h - g+_i|| / alpha) - logsumexp_j(-||h - g-_j|| / alpha)`` over the final
  states of desired-mode (``g+``) and undesired-mode (``g-``) episodes.
* Sampling follows ``grad_a G`` several times per denoising step: DDIM for the Diffusion Policy (:mod:`.ddim`),
  Euler flow matching for π0.5 (:mod:`.flow`). How a backbone is read and its sampler guided is its
  :class:`~more_framework.plugin_api.guidance.SamplerGuidance`, registered through the
  ``more_register_sampler_guidance`` hook (the two built-in ones by ``plugins/methods/plugin.py``); DynaGuide
  works on exactly the backbones that have one.

The result is a *steered* policy: a wrapper whose ``predict_action_chunk`` runs the guided sampler, so it costs
several times the base policy's inference (the paper measures 8.47x on Push-Wall); it is not published to the zoo.
"""

from __future__ import annotations

import time

import torch
from pydantic import BaseModel, ConfigDict, Field

from more_framework.plugin_api import EditMethod, MethodContext, MethodOutput, SamplerGuidance, fine_tune

from .dynamics import DynamicsModel


def _in_batches(fn, obs: dict, batch: int = 256) -> torch.Tensor:
    n = len(next(iter(obs.values())))
    return torch.cat([fn({k: v[i:i + batch] for k, v in obs.items()}) for i in range(0, n, batch)])


class DynaGuideOptions(BaseModel):
    """The ``dynaguide`` method's options (``method.options`` / ``more compare -o dynaguide.KEY=VALUE``)."""

    model_config = ConfigDict(extra="forbid")

    train_steps: int = Field(default=3000, ge=1, description="gradient steps of the dynamics model")
    lr: float = Field(default=1e-3, gt=0, description="its AdamW learning rate")
    batch_size: int = Field(default=256, ge=1)
    hidden: int = Field(default=256, ge=1, description="width of the dynamics model")
    layers: int = Field(default=3, ge=1, description="its hidden layers")
    clean_fraction: float = Field(default=0.2, ge=0, le=1, description="share of clean (not noised) action inputs")
    alpha: float = Field(default=1.0, gt=0, description="temperature of the guidance metric")
    scale: float = Field(default=1.0, ge=0, description="guidance strength")
    iterations: int = Field(default=4, ge=1, description="guided updates per denoising step")
    max_examples: int | None = Field(default=None, ge=1, description="at most this many desired and undesired "
                                     "episodes' final states (all if omitted)")


class DynaGuideMethod(EditMethod):
    """Inference-time guidance of the backbone's sampler by a learned final-state dynamics model (steered, not
    edited)."""

    name = "dynaguide"
    kind = "steered"
    options_model = DynaGuideOptions

    def __init__(self, **options):
        super().__init__(**options)
        o = self.options
        self.train_steps, self.lr, self.batch_size = o.train_steps, o.lr, o.batch_size
        self.hidden, self.layers, self.clean_fraction = o.hidden, o.layers, o.clean_fraction
        self.alpha, self.scale, self.iterations, self.max_examples = o.alpha, o.scale, o.iterations, o.max_examples
        self._models: dict[int, DynamicsModel] = {}

    def report_section(self, report) -> list[str]:
        """The dynamics model's held-out error per training seed and the examples each target was steered by."""
        o = report.method_settings or {}
        L = ["## DynaGuide", ""]
        if o:
            L += [f"Dynamics model: {o.get('train_steps')} steps, {o.get('layers')} x {o.get('hidden')}; guidance "
                  f"scale {o.get('scale')}, alpha {o.get('alpha')}, {o.get('iterations')} iterations per denoising "
                  "step.", ""]
        L += ["| training seed | dynamics held-out MSE | target | desired examples | undesired examples |",
              "|---|---|---|---|---|"]
        for t in report.targets:
            for ps in t.edited.per_seed:
                mse = report.prepare.get(str(ps.training_seed), {}).get("dynamics_val_mse", float("nan"))
                L.append(f"| {ps.training_seed} | {mse:.4g} | {t.label} | {ps.edit.get('positives')} | "
                         f"{ps.edit.get('negatives')} |")
        return L + [""]

    def backbone_problem(self, backbone: str, registry) -> str | None:
        """DynaGuide runs on a backbone that has sampler guidance registered (``more_register_sampler_guidance``)."""
        return registry.guidance_problem(backbone)

    # ------------------------------------------------------------------------------------------- dynamics
    @staticmethod
    def _guidance(ctx: MethodContext) -> SamplerGuidance:
        return ctx.registry.guidance(ctx.backbone.name)

    def _final_states(self, ctx: MethodContext, episodes: list[int]) -> torch.Tensor:
        guide, finals = self._guidance(ctx), []
        with torch.no_grad():
            for i in episodes:
                e = ctx.data.episodes[i]
                obs = {k: torch.as_tensor(v[-1:]).unsqueeze(0) for k, v in e.observations.items()}
                finals.append(guide.final_state(ctx.base, obs))
        return torch.cat(finals)

    def _targets(self, ctx: MethodContext, windows) -> torch.Tensor:
        finals = self._final_states(ctx, list(range(len(ctx.data.episodes))))
        return finals[windows.episode]

    def _noisy(self, guide: SamplerGuidance, base, x0: torch.Tensor, gen: torch.Generator) -> torch.Tensor:
        xt = guide.noised(base, x0, gen)
        clean = torch.rand(x0.shape[0], generator=gen) < self.clean_fraction
        return torch.where(clean.view(-1, 1, 1).to(x0.device), x0, xt)

    def prepare(self, ctx: MethodContext, seed: int) -> dict:
        base, guide = ctx.base, self._guidance(ctx)
        torch.manual_seed(seed)
        gen = torch.Generator().manual_seed(seed)
        tr, va = ctx.data.train, ctx.data.val
        with torch.no_grad():
            c_tr = _in_batches(lambda o: guide.condition(base, o), tr.obs)
            a_tr = guide.clean_actions(base, tr.action)
            y_tr = self._targets(ctx, tr)
            c_va = _in_batches(lambda o: guide.condition(base, o), va.obs)
            a_va = guide.clean_actions(base, va.action)
            y_va = self._targets(ctx, va)
        model = DynamicsModel(c_tr.shape[1], a_tr[0].numel(), y_tr.shape[1], self.hidden, self.layers)
        vgen = torch.Generator().manual_seed(seed + 1)
        a_va_noisy = self._noisy(guide, base, a_va, vgen)

        def train_step(step: int) -> torch.Tensor:
            idx = torch.randint(0, len(a_tr), (self.batch_size,), generator=gen)
            pred = model(c_tr[idx], self._noisy(guide, base, a_tr[idx], gen))
            return ((pred - y_tr[idx]) ** 2).mean()

        def held_out() -> float:
            with torch.no_grad():
                return float(((model(c_va, a_va_noisy) - y_va) ** 2).mean())

        # AdamW's default weight decay (1e-2), as the dynamics model has always been trained
        r = fine_tune(model, train_step, held_out, steps=self.train_steps, val_every=100, lr=self.lr,
                      weight_decay=1e-2, description=f"DynaGuide dynamics model (seed {seed})")
        model.eval()
        for p in model.parameters():
            p.requires_grad_(False)
        self._models[seed] = model
        return {"dynamics_val_mse": r.best_value, "dynamics_train_s": r.wall_s}

    def apply(self, ctx: MethodContext, target: tuple[str, ...], seed: int) -> MethodOutput:
        t0 = time.time()
        train_eps = ctx.data.train_episodes
        des = [i for i in train_eps if ctx.data.labels[i] in target]
        und = [i for i in train_eps if ctx.data.labels[i] not in target]  # the editing data has no unlabeled
        if self.max_examples:
            des, und = des[: self.max_examples], und[: self.max_examples]
        pos = self._final_states(ctx, des)
        neg = self._final_states(ctx, und) if und else None
        policy = self._guidance(ctx).steer(ctx.base, self._models[seed], pos, neg, self.scale, self.alpha,
                                           self.iterations)
        policy.eval()
        return MethodOutput(policy, {"positives": len(des), "negatives": len(und), "scale": self.scale,
                                     "alpha": self.alpha, "iterations": self.iterations}, time.time() - t0)
