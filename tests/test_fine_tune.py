"""The shared fine-tune loop (``more_framework.training.fine_tune``) on a one-weight problem: its held-out
schedule, the step-0 check that is never a candidate, best-checkpoint selection, early stopping and the EMA."""

import pytest
import torch

from more_framework.plugin_api import FineTuneResult, fine_tune


def _problem(values=None):
    """A one-weight module pulled towards 1; ``held_out`` gives ``values`` in turn (else the distance to 1) and
    records the weight it saw."""
    module = torch.nn.Linear(1, 1, bias=False)
    with torch.no_grad():
        module.weight.fill_(0.0)
    seen, values = [], list(values) if values is not None else None

    def train_step(step):
        loss = (module.weight - 1.0).pow(2).sum()
        return loss, {"w": module.weight.sum()}

    def held_out():
        seen.append(float(module.weight.detach()))
        v = values.pop(0) if values is not None else abs(seen[-1] - 1.0)
        return v, {"val_w": seen[-1]}

    return module, train_step, held_out, seen


def test_schedule_step_zero_and_best_checkpoint():
    module, train_step, held_out, seen = _problem([0.0, 5.0, 1.0, 3.0, 4.0])
    r = fine_tune(module, train_step, held_out, steps=7, val_every=2, lr=0.1, eval_at_start=True)
    assert isinstance(r, FineTuneResult)
    assert [h["step"] for h in r.history] == [0, 2, 4, 6, 7]  # every val_every steps and the last
    assert list(r.history[0]) == ["step", "val_loss", "val_w"]
    assert list(r.history[1]) == ["step", "loss", "w", "val_loss", "val_w"]
    # step 0 had the lowest value but is not a candidate; the module holds the step-4 weights
    assert (r.best_step, r.best_value, r.steps_run) == (4, 1.0, 7)
    assert float(module.weight.detach()) == seen[2]


def test_patience_counts_checks_without_improvement():
    module, train_step, held_out, _ = _problem([2.0, 1.0, 1.5, 1.0, 0.5])
    r = fine_tune(module, train_step, held_out, steps=50, val_every=1, lr=0.1, patience=2)
    assert [h["step"] for h in r.history] == [1, 2, 3, 4]  # a tie is no improvement
    assert (r.best_step, r.steps_run) == (2, 4)


def test_ema_weights_are_evaluated_and_kept():
    plain, ema = _problem(), _problem()
    fine_tune(plain[0], *plain[1:3], steps=6, val_every=3, lr=0.1)
    r = fine_tune(ema[0], *ema[1:3], steps=6, val_every=3, lr=0.1, ema_decay=0.5)
    # the checks saw the EMA weights, which lag behind the trained ones (those a run without EMA sees), and the
    # module ends with the EMA weights of the best check
    assert all(e < p for e, p in zip(ema[3], plain[3]))
    best = [h["step"] for h in r.history].index(r.best_step)
    assert float(ema[0].weight.detach()) == ema[3][best]


def test_no_finite_held_out_value_is_an_error():
    module, train_step, held_out, _ = _problem([float("nan")] * 3)
    with pytest.raises(RuntimeError, match="NaN or infinite"):
        fine_tune(module, train_step, held_out, steps=3, val_every=1, lr=0.1)
