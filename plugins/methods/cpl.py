"""The ``cpl`` baseline: Contrastive Preference Learning (Hejna et al., 2024) as a post-hoc edit.

Preference pairs are (desired-mode segment, undesired-mode segment) with the desired one preferred. CPL scores a
segment by ``alpha * sum_t log pi(a_t | s_t)`` and minimises ``-log sigmoid(score+ - lambda * score-)``; lambda < 1 is
the authors' conservative bias, and an optional BC term on the preferred data keeps the policy near the data.

Scale of the BC term: a segment's score sums the surrogate over its windows and chunk elements (8 windows x a
16 x 2 chunk = 256 terms on Push-T), while the BC loss is a per-element mean; the defaults (``alpha`` 0.1, ``bc_coeff`` 25 ~ 0.1 x
256) weigh the two alike. Without the BC anchor (``bc_coeff=0``)
the contrastive term alone either leaves the modes unchanged or, at larger step sizes, pushes the undesired
segments' likelihood down until the policy no longer completes the task (docs/results.md).

A diffusion policy has no tractable log-likelihood, so ``log pi`` is replaced by the Diffusion-DPO surrogate: the
negative denoising error of the policy *relative to the frozen original policy*, both evaluated at the same
diffusion step and noise (``-(||eps - eps_theta||^2 - ||eps - eps_ref||^2)``, summed over the chunk). Sharing the
draws is backbone-agnostic: the same generator state is replayed for the policy and the reference, so any backbone
whose ``bc_loss`` is a per-sample denoising / flow-matching error works.
"""

from __future__ import annotations

import copy
from typing import Literal

import torch
import torch.nn.functional as F
from pydantic import BaseModel, ConfigDict, Field

from more_framework.plugin_api import EditMethod, MethodContext, MethodOutput, Windows, fine_tune


def cpl_loss(score_pos: torch.Tensor, score_neg: torch.Tensor, bias: float = 1.0) -> torch.Tensor:
    """Per-pair CPL loss ``-log( e^{s+} / (e^{s+} + e^{lambda s-}) ) = softplus(-(s+ - lambda s-))``."""
    return F.softplus(-(score_pos - bias * score_neg))


def _replay(gen_state: torch.Tensor) -> torch.Generator:
    g = torch.Generator()
    g.set_state(gen_state)
    return g


def relative_log_likelihood(policy, reference, batch: dict, generator: torch.Generator) -> torch.Tensor:
    """Per-window surrogate ``log pi_theta - log pi_ref`` (up to scale): the reference's denoising error minus the
    policy's, both at the same diffusion step and noise (the generator's draws are replayed for both)."""
    state = generator.get_state()
    g = _replay(state)
    err = policy.bc_loss(batch, generator=g)
    with torch.no_grad():
        err_ref = reference.bc_loss(batch, generator=_replay(state))
    generator.set_state(g.get_state())  # the caller's generator moves on past the shared draws
    n_elem = batch["action"][0].numel()
    return -(err - err_ref) * n_elem  # bc_loss is a mean over the chunk; the surrogate sums over it


def sample_segments(w: Windows, n: int, length: int, gen: torch.Generator) -> torch.Tensor:
    """Indices ``(n, length)`` of consecutive windows of one episode each (episodes shorter than ``length``
    contribute their whole length, padded by repeating the last window)."""
    eps = torch.unique(w.episode)
    pick = eps[torch.randint(0, len(eps), (n,), generator=gen)]
    out = torch.empty(n, length, dtype=torch.long)
    for i, e in enumerate(pick):
        idx = torch.nonzero(w.episode == e).squeeze(1)
        start = int(torch.randint(0, max(1, len(idx) - length + 1), (1,), generator=gen))
        seg = idx[start:start + length]
        if len(seg) < length:
            seg = torch.cat([seg, seg[-1:].repeat(length - len(seg))])
        out[i] = seg
    return out


#: CPL's own step budget and learning rate, used when neither its options nor ``budget_from`` give them (MoRE's
#: edit defaults, so that a comparison spends the same budget on both)
DEFAULT_STEPS = 300
DEFAULT_LR = 1e-4


class CPLOptions(BaseModel):
    """The ``cpl`` method's options (``method.options`` / ``more compare -o cpl.KEY=VALUE``)."""

    model_config = ConfigDict(extra="forbid")

    steps: int | None = Field(default=None, ge=1, description="gradient steps; default: the budget_from section's "
                              f"steps, else {DEFAULT_STEPS}")
    lr: float | None = Field(default=None, gt=0, description="AdamW learning rate; default: the budget_from "
                             f"section's lr, else {DEFAULT_LR}")
    budget_from: Literal["edit"] | None = Field(
        default="edit", description="the spec section whose steps and lr CPL takes when its own are not given: "
        "'edit' (MoRE's edit section, so that a comparison gives both methods one budget) or null (CPL's own "
        f"defaults, {DEFAULT_STEPS} steps at {DEFAULT_LR})")
    pairs: int = Field(default=16, ge=1, description="preference pairs per step")
    segment_length: int = Field(default=8, ge=1, description="consecutive windows per segment")
    alpha: float = Field(default=0.1, description="temperature of the segment score alpha * sum log pi")
    bias: float = Field(default=0.5, gt=0, le=1, description="conservative bias lambda on the dispreferred score")
    bc_coeff: float = Field(default=25.0, ge=0, description="weight of the BC term on the preferred segments")
    weight_decay: float = Field(default=0.0, ge=0)
    val_every: int = Field(default=25, ge=1, description="held-out CPL loss every N steps; the best is kept")
    val_pairs: int = Field(default=64, ge=1, description="held-out preference pairs")


class CPLMethod(EditMethod):
    """Contrastive Preference Learning on desired-vs-undesired segments (Diffusion-DPO likelihood surrogate)."""

    name = "cpl"
    kind = "edited"
    options_model = CPLOptions

    def __init__(self, **options):
        super().__init__(**options)
        o = self.options
        self.steps, self.lr, self.pairs, self.segment_length = o.steps, o.lr, o.pairs, o.segment_length
        self.alpha, self.bias, self.bc_coeff, self.weight_decay = o.alpha, o.bias, o.bc_coeff, o.weight_decay
        self.val_every, self.val_pairs = o.val_every, o.val_pairs

    def budget(self, spec) -> tuple[int, float]:
        """Steps and learning rate: the options', else the ``budget_from`` section's, else CPL's defaults."""
        src = getattr(spec, self.options.budget_from, None) if self.options.budget_from else None
        steps = self.steps or getattr(src, "steps", None) or DEFAULT_STEPS
        lr = self.lr or getattr(src, "lr", None) or DEFAULT_LR
        return steps, lr

    def batch_size(self, spec) -> int:
        """A step holds both segments of every pair, and the preferred ones again for the BC term."""
        return self.pairs * self.segment_length * (2 + int(self.bc_coeff > 0))

    def settings(self, spec) -> dict:
        steps, lr = self.budget(spec)
        return {**self.options.model_dump(), "steps": steps, "lr": lr}

    def report_section(self, report) -> list[str]:
        """CPL's settings and, per training seed and target, the checkpoint kept (best held-out CPL loss)."""
        s = report.method_settings or {}
        L = ["## CPL", ""]
        if s:
            L += [f"Steps {s.get('steps')}, lr {s.get('lr')}, alpha {s.get('alpha')}, lambda {s.get('bias')}, "
                  f"BC weight {s.get('bc_coeff')}, {s.get('pairs')} pairs of {s.get('segment_length')} windows per "
                  "step.", ""]
        L += ["| training seed | target | best step | held-out loss | edit wall s |", "|---|---|---|---|---|"]
        for t in report.targets:
            for ps in t.edited.per_seed:
                L.append(f"| {ps.training_seed} | {t.label} | {ps.edit.get('best_step')} | "
                         f"{ps.edit.get('best_val_loss', float('nan')):.4f} | {ps.edit.get('wall_s', 0.0):.0f} |")
        return L + [""]

    def _loss(self, policy, ref, pos: dict, neg: dict, gen: torch.Generator, n: int):
        """CPL loss of ``n`` pairs; each pair's two segments share their diffusion steps and noise."""
        L = self.segment_length
        state = gen.get_state()
        lp_pos = relative_log_likelihood(policy, ref, pos, _replay(state)).view(n, L)
        g = _replay(state)
        lp_neg = relative_log_likelihood(policy, ref, neg, g).view(n, L)
        gen.set_state(g.get_state())
        s_pos, s_neg = self.alpha * lp_pos.sum(1), self.alpha * lp_neg.sum(1)
        loss = cpl_loss(s_pos, s_neg, self.bias).mean()
        acc = float((s_pos > s_neg).float().mean())
        if self.bc_coeff > 0:
            loss = loss + self.bc_coeff * policy.bc_loss(pos, generator=gen).mean()
        return loss, acc

    def apply(self, ctx: MethodContext, target: tuple[str, ...], seed: int) -> MethodOutput:
        steps, lr = self.budget(ctx.spec)
        des_tr, und_tr = ctx.data.split_by_target(target, "train")
        des_va, und_va = ctx.data.split_by_target(target, "val")
        if not len(des_tr) or not len(und_tr):
            raise ValueError(f"cpl needs both desired and undesired episodes for target {target}")
        ref = ctx.base
        ref.eval()
        policy = copy.deepcopy(ctx.base)
        policy.train()
        editable = {id(p) for p in policy.editable_parameters()}
        for p in policy.parameters():
            p.requires_grad_(id(p) in editable)
        gen = torch.Generator().manual_seed(seed)
        vgen = torch.Generator().manual_seed(20_000 + seed)
        vpos = des_va.batch(sample_segments(des_va, self.val_pairs, self.segment_length, vgen).flatten())
        vneg = und_va.batch(sample_segments(und_va, self.val_pairs, self.segment_length, vgen).flatten())

        def held_out():
            policy.eval()
            with torch.no_grad():
                loss, acc = self._loss(policy, ref, vpos, vneg, torch.Generator().manual_seed(30_000 + seed),
                                       self.val_pairs)
            policy.train()
            return float(loss), {"val_accuracy": acc}

        def train_step(step: int):
            pos = des_tr.batch(sample_segments(des_tr, self.pairs, self.segment_length, gen).flatten())
            neg = und_tr.batch(sample_segments(und_tr, self.pairs, self.segment_length, gen).flatten())
            loss, acc = self._loss(policy, ref, pos, neg, gen, self.pairs)
            return loss, {"accuracy": acc}

        r = fine_tune(policy, train_step, held_out, steps=steps, val_every=self.val_every, lr=lr,
                      weight_decay=self.weight_decay, eval_at_start=True,
                      description=f"CPL -> {'+'.join(target)} (seed {seed})")
        for p in policy.parameters():
            p.requires_grad_(True)
        policy.eval()
        return MethodOutput(policy, {"best_step": r.best_step, "best_val_loss": r.best_value, "history": r.history,
                                     "alpha": self.alpha, "bias": self.bias, "bc_coeff": self.bc_coeff}, r.wall_s)
