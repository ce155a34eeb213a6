"""The fine-tune loop shared by the methods: a few gradient steps on a module, the best held-out checkpoint kept.

MoRE's gated edit, its mode classifier, CPL and DynaGuide's dynamics model all run it. The caller owns the data
and its randomness: ``train_step(step)`` draws its own batch (from its own generator) and returns the training
loss, ``held_out()`` returns the held-out value (lower is better). The loop owns the rest: AdamW (or a given
optimizer), an optional EMA of the weights (diffusers' ``EMAModel``, swapped in for every held-out evaluation and
checkpoint), the held-out schedule (every ``val_every`` steps and at the last step), selection of the checkpoint
with the lowest held-out value, optional early stopping, the progress bar and the history rows. It draws no random
numbers itself and changes neither the module's train / eval mode nor its ``requires_grad`` flags.
"""

from __future__ import annotations

import copy
import time
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field

import torch

from ..progress import progress_bar

#: ``train_step(step)`` returns the loss tensor, or ``(loss, extras)``: scalars logged with the loss
TrainStep = Callable[[int], "torch.Tensor | tuple[torch.Tensor, Mapping]"]
#: ``held_out()`` returns the held-out value, or ``(value, extras)``: scalars logged with it
HeldOut = Callable[[], "float | tuple[float, Mapping]"]


@dataclass
class FineTuneResult:
    best_step: int
    best_value: float
    history: list[dict] = field(default_factory=list)
    wall_s: float = 0.0
    steps_run: int = 0  # less than ``steps`` after an early stop


def _split(out) -> tuple:
    return out if isinstance(out, tuple) else (out, {})


def _scalars(extras: Mapping) -> dict:
    """Tensors as floats (detached), other values as they are."""
    return {k: float(v.detach()) if isinstance(v, torch.Tensor) else v for k, v in extras.items()}


def fine_tune(module: torch.nn.Module, train_step: TrainStep, held_out: HeldOut, *, steps: int,
              val_every: int, params: Iterable[torch.nn.Parameter] | None = None,
              optimizer: torch.optim.Optimizer | None = None, lr: float = 1e-4, weight_decay: float = 0.0,
              ema_decay: float | None = None, eval_at_start: bool = False, patience: int | None = None,
              description: str = "fine-tune") -> FineTuneResult:
    """Run ``steps`` gradient steps on ``module`` and load the weights of its best held-out checkpoint.

    ``params`` are the weights trained (default: the module's parameters that require grad); the optimizer is
    ``AdamW(params, lr=lr, weight_decay=weight_decay)`` unless ``optimizer`` is given. ``ema_decay`` (None or 0:
    off) keeps an EMA of ``params``, whose weights are the ones evaluated and kept. ``held_out`` runs every
    ``val_every`` steps and at the last step; each such check is a candidate, and the lowest value wins (the first
    one on a tie). ``eval_at_start`` also evaluates the module before the first step: recorded in the history as
    step 0, never a candidate. ``patience``: stop after that many checks in a row without a new best.

    History rows: ``{"step", "loss", **train extras, "val_loss", **held-out extras}`` (the step-0 row has no
    training part). Raises ``RuntimeError`` when every held-out value was NaN or infinite (nothing to load).
    """
    params = [p for p in module.parameters() if p.requires_grad] if params is None else list(params)
    opt = optimizer if optimizer is not None else torch.optim.AdamW(params, lr=lr, weight_decay=weight_decay)
    ema = None
    if ema_decay:
        from diffusers.training_utils import EMAModel

        ema = EMAModel(params, decay=ema_decay)

    t0 = time.time()
    history = []
    if eval_at_start:
        value, extras = _split(held_out())
        history.append({"step": 0, "val_loss": value, **_scalars(extras)})
    best_value, best_step, best_state, bad_checks, step = float("inf"), 0, None, 0, 0
    with progress_bar(total=steps, description=description) as bar:
        for step in range(1, steps + 1):
            loss, train_extras = _split(train_step(step))
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            if ema is not None:
                ema.step(params)
            bar.advance(1)
            if step % val_every and step != steps:
                continue
            if ema is not None:  # evaluate and keep the EMA weights
                ema.store(params)
                ema.copy_to(params)
            value, extras = _split(held_out())
            history.append({"step": step, "loss": float(loss.detach()), **_scalars(train_extras),
                            "val_loss": value, **_scalars(extras)})
            improved = value < best_value
            if improved:
                best_value, best_step, best_state = value, step, copy.deepcopy(module.state_dict())
            if ema is not None:
                ema.restore(params)
            bad_checks = 0 if improved else bad_checks + 1
            if patience is not None and bad_checks >= patience:
                break
    if best_state is None:
        raise RuntimeError(f"{description}: every held-out value was NaN or infinite; there is no checkpoint to "
                           "keep")
    module.load_state_dict(best_state)
    return FineTuneResult(best_step, best_value, history, time.time() - t0, step)
