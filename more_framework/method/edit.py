"""The gated MoRE edit (paper Eq. 3-5): a short fine-tune of the policy's editable weights.

Each step draws a batch of desired-mode windows (retain: the backbone's own BC loss) and a batch of
undesired-mode windows (redirect: the subset loss of the *frozen* classifier on features recomputed under the
current policy, applied only where the source mode's probability is below tau). Of the checkpoints saved every
``val_every`` steps, the one with the lowest held-out editing loss (same objective, fixed noise) is returned. The classifier never becomes part of the
policy: the result has exactly the base policy's modules and inference path.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Callable
from dataclasses import dataclass, field

import torch

from ..data.windows import Windows
from ..plugin_api.interfaces import FeatureExtractor, Policy
from ..training.fine_tune import fine_tune
from .losses import ObjectiveTerms, more_objective, source_gate, subset_redirect_loss


@dataclass
class EditSettings:
    gamma: float = 0.005
    tau: float = 0.5
    steps: int = 300
    lr: float = 1e-4
    weight_decay: float = 0.0
    batch_size: int = 128
    val_every: int = 25
    retain: bool = True
    redirect: bool = True
    ema: float | None = None
    patience: int | None = None  # held-out checks without a new best before the edit stops (None: all steps)
    anchor: float = 0.0  # weight of the anchor to the base on desired samples (0: off, the paper's objective)
    #: the returned weights ``base + interpolate * (edited - base)`` (WiSE-FT style; None: the edited ones); a list
    #: of factors: the one whose weights have the lowest held-out editing loss (the criterion that keeps the step)
    interpolate: float | list[float] | None = None


@dataclass
class EditResult:
    policy: Policy
    best_step: int
    best_val_loss: float
    history: list[dict] = field(default_factory=list)
    wall_s: float = 0.0
    steps_run: int | None = None
    #: with ``EditSettings.interpolate``: the factor kept and the held-out terms at its weights (with a list of
    #: factors, every one tried under ``"tried"``)
    interpolated: dict | None = None


def objective_on_batch(policy: Policy, extractor: FeatureExtractor, classifier: torch.nn.Module,
                       des: dict | None, undes: dict | None, in_target: torch.Tensor, s: EditSettings,
                       generator: torch.Generator | None = None, reference: Policy | None = None,
                       anchor_batch: dict | None = None) -> ObjectiveTerms:
    """The MoRE objective on one desired batch and one undesired batch (plus, with ``s.anchor``, the anchor to
    the frozen ``reference`` policy on ``anchor_batch``, the desired batch when none is given)."""
    retain = red = gate = None
    if s.retain and des is not None:
        retain = policy.bc_loss(des, generator=generator)
    if s.redirect and undes is not None:
        logits = classifier(extractor.features(policy, undes, generator=generator).float())
        gate = source_gate(logits, undes["mode"], s.tau)
        red = subset_redirect_loss(logits, in_target)
    if retain is None and red is None:
        raise ValueError("the edit has no samples: no desired-mode data for retain and no undesired-mode data "
                         "for redirect")
    terms = more_objective(retain, red, gate, s.gamma)
    on = des if anchor_batch is None else anchor_batch
    if s.anchor and on is not None:
        if reference is None:
            raise ValueError("edit.anchor needs the base policy to anchor to")
        terms.anchor = policy.anchor_loss(on, reference, generator=generator).mean()
        terms.total = terms.total + s.anchor * terms.anchor
    return terms


@torch.no_grad()
def with_frozen_inputs(policy: Policy, windows: Windows, batch_size: int = 256) -> Windows:
    """``windows`` with the entries of :meth:`Policy.frozen_inputs` added (computed in eval mode on the policy's
    device, kept on the CPU), or ``windows`` itself when the policy gives none (or, written before the method
    existed, does not have it, or keeps the default)."""
    frozen_inputs = getattr(policy, "frozen_inputs", None)
    if frozen_inputs is None or getattr(type(policy), "frozen_inputs", None) is Policy.frozen_inputs \
            or not len(windows):
        return windows
    was_training = policy.training
    policy.eval()
    try:
        parts: dict[str, list[torch.Tensor]] = {}
        for i in range(0, len(windows), batch_size):
            out = frozen_inputs(windows.batch(torch.arange(i, min(i + batch_size, len(windows))))["obs"])
            if not out:
                return windows
            for k, v in out.items():
                parts.setdefault(k, []).append(v.detach().cpu())
    finally:
        policy.train(was_training)
    return windows.with_obs({k: torch.cat(v) for k, v in parts.items()})


def run_edit(base: Policy, extractor: FeatureExtractor, classifier: torch.nn.Module,
             des_train: Windows, undes_train: Windows, des_val: Windows, undes_val: Windows,
             in_target: torch.Tensor, settings: EditSettings, seed: int = 0,
             description: str = "MoRE edit", anchor_windows: tuple[Windows, Windows] | None = None,
             observe: Callable[[Policy], None] | None = None) -> EditResult:
    """The edit; ``anchor_windows`` (train, held-out), where given, are what the anchor is computed on instead of
    the desired-mode windows (``edit.anchor_rollouts``). ``observe(policy)``, where given, is called at every
    held-out check (step 0 included) with the policy in eval mode: for diagnostics that follow the edit's path
    (``scripts/edit_path.py``); it takes no part in the edit or in the choice of the checkpoint."""
    s = settings
    if anchor_windows is not None and not (s.anchor and len(anchor_windows[0])):
        raise ValueError("anchor windows need edit.anchor > 0 and at least one training window")
    policy = copy.deepcopy(base)
    policy.train()
    editable = {id(p) for p in policy.editable_parameters()}
    for p in policy.parameters():
        p.requires_grad_(id(p) in editable)
    classifier.eval()
    for p in classifier.parameters():
        p.requires_grad_(False)
    device = next(iter(policy.parameters())).device
    if device.type != "cpu":  # where the features are computed (runtime.device)
        classifier = copy.deepcopy(classifier).to(device)
    params = [p for p in policy.parameters() if p.requires_grad]
    # what the frozen parts compute from each window (a frozen image encoder's features), once instead of every step
    des_train, undes_train, des_val, undes_val = (with_frozen_inputs(policy, w)
                                                  for w in (des_train, undes_train, des_val, undes_val))
    if anchor_windows is not None:
        anchor_windows = tuple(with_frozen_inputs(policy, w) for w in anchor_windows)
    gen = torch.Generator().manual_seed(seed)
    torch.manual_seed(seed)

    # held-out batches; re-seeding the generator redraws the same noise and diffusion steps every time, so the
    # selection criterion is comparable across steps whatever the backbone draws
    vdes = des_val.batch(torch.arange(len(des_val))) if len(des_val) else None
    vund = undes_val.batch(torch.arange(len(undes_val))) if len(undes_val) else None
    a_train, a_val = anchor_windows if anchor_windows is not None else (None, None)
    vanc = a_val.batch(torch.arange(len(a_val))) if a_val is not None and len(a_val) else None

    def train_step(step: int):
        des = des_train.batch(torch.randint(0, len(des_train), (s.batch_size,), generator=gen)) \
            if len(des_train) else None
        und = undes_train.batch(torch.randint(0, len(undes_train), (s.batch_size,), generator=gen)) \
            if len(undes_train) else None
        anc = a_train.batch(torch.randint(0, len(a_train), (s.batch_size,), generator=gen)) \
            if a_train is not None else None
        t = objective_on_batch(policy, extractor, classifier, des, und, in_target, s, generator=gen, reference=base,
                               anchor_batch=anc)
        extras = {"retain": t.retain, "redirect": t.redirect, "gate": t.gate_fraction}
        return t.total, ({**extras, "anchor": t.anchor} if t.anchor is not None else extras)

    def held_out(observed: bool = True):
        policy.eval()
        with torch.no_grad():
            v = objective_on_batch(policy, extractor, classifier, vdes, vund, in_target, s,
                                   generator=torch.Generator().manual_seed(10_000 + seed), reference=base,
                                   anchor_batch=vanc)
            if observe is not None and observed:
                observe(policy)
        policy.train()
        extras = {"val_retain": float(v.retain), "val_redirect": float(v.redirect), "val_gate": v.gate_fraction}
        return float(v.total), ({**extras, "val_anchor": float(v.anchor)} if v.anchor is not None else extras)

    # the base policy (step 0) is reported but is not a candidate: the result is always an edited checkpoint;
    # with EMA on (as in the backbones' training recipe) the checkpoints are the EMA weights
    r = fine_tune(policy, train_step, held_out, steps=s.steps, val_every=s.val_every, params=params, lr=s.lr,
                  weight_decay=s.weight_decay, ema_decay=s.ema, eval_at_start=True, patience=s.patience,
                  description=description)
    interpolated = None
    if s.interpolate is not None:
        interpolated = choose_interpolation(policy, base, params, s.interpolate, lambda: held_out(observed=False))
    for p in policy.parameters():
        p.requires_grad_(True)
    policy.eval()
    return EditResult(policy, r.best_step, r.best_value, r.history, r.wall_s, r.steps_run, interpolated)


def choose_interpolation(policy: Policy, base: Policy, params: list[torch.nn.Parameter],
                         factors: float | list[float] | tuple[float, ...], held_out: Callable[[], tuple]) -> dict:
    """Interpolate the kept checkpoint toward ``base`` (:func:`interpolate_weights`) at the factor, or, given
    several, at the one whose weights have the lowest finite held-out editing loss (``held_out()``: the edit's own
    check, same noise); returns that factor with its held-out terms (and, with several, every one tried)."""
    many = isinstance(factors, (list, tuple))
    edited = [p.detach().clone() for p in params]

    def at(factor: float) -> None:
        with torch.no_grad():
            for p, e in zip(params, edited):
                p.copy_(e)
        interpolate_weights(policy, base, params, factor)

    tried = []
    for f in factors if many else [factors]:
        at(f)
        value, extras = held_out()
        tried.append({"factor": f, "val_loss": value, **extras})
    finite = [x for x in tried if math.isfinite(x["val_loss"])]
    if not finite:
        raise ValueError(f"edit.interpolate: the held-out editing loss is not finite at any factor {factors}")
    best = min(finite, key=lambda x: x["val_loss"])  # a tie keeps the first in the list
    if not many:
        return best
    at(best["factor"])
    return {**best, "tried": tried}


@torch.no_grad()
def interpolate_weights(policy: Policy, base: Policy, params: list[torch.nn.Parameter], factor: float) -> None:
    """Set each of ``params`` (the edited policy's trained weights) to ``base + factor * (edited - base)``, in
    place: a point on the straight line between the two in weight space (``factor`` 1: the edit, 0: the base), as
    WiSE-FT does for fine-tuned models. Same modules and shapes, so the inference cost is the base's.

    LoRA adapters (``runtime.lora``: the weight change is ``B A``, with ``B`` zero in the base) are interpolated in
    ``B`` alone, so that the merged change is exactly ``factor`` times the edit's. Floating-point buffers that the
    edit changed (a BatchNorm's running statistics, updated while the edit ran in train mode) are interpolated
    the same way, so that the whole state lies on that line."""
    if not 0 < factor <= 1:
        raise ValueError(f"the interpolation factor must lie in (0, 1], got {factor}")
    base_of, trained = dict(base.named_parameters()), {id(p) for p in params}
    for name, p in policy.named_parameters():
        if id(p) not in trained or ".lora_A." in name:
            continue
        b = base_of.get(name)
        if b is None or b.shape != p.shape:
            raise ValueError(f"cannot interpolate {name}: the base has no parameter of that name and shape")
        p.copy_(b.to(p.device, p.dtype).lerp(p, factor))
    base_buffers = dict(base.named_buffers())
    for name, buf in policy.named_buffers():
        b = base_buffers.get(name)
        if buf.is_floating_point() and b is not None and b.shape == buf.shape and not torch.equal(b.to(buf), buf):
            buf.copy_(b.to(buf.device, buf.dtype).lerp(buf, factor))
