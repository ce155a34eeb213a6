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


def test_more_edit_patience_stops_early_and_keeps_the_best(tmp_path):
    """``edit.patience``: the MoRE edit stops after that many held-out checks without a new best, keeping the best
    checkpoint; without it every step runs (the paper's schedule)."""
    import torch

    from more_framework.data.windows import Windows
    from more_framework.method.classifier import ModeClassifier
    from more_framework.method.edit import EditSettings, run_edit

    torch.manual_seed(0)

    class Tiny(torch.nn.Module):
        n_obs_steps, horizon, n_action_steps = 1, 2, 1

        def __init__(self):
            super().__init__()
            self.lin = torch.nn.Linear(3, 4)

        def editable_parameters(self):
            return list(self.parameters())

        def bc_loss(self, batch, generator=None):
            return ((self.lin(batch["obs"]["state"][:, 0]) - batch["action"].flatten(1)) ** 2).mean(1)

    class Feat:
        def features(self, policy, batch, generator=None):
            return policy.lin(batch["obs"]["state"][:, 0])

    def windows(n, mode):
        return Windows(obs={"state": torch.randn(n, 1, 3)}, action=torch.randn(n, 2, 2),
                       mode=torch.full((n,), mode), episode=torch.arange(n), step=torch.zeros(n, dtype=torch.long))

    des, und = windows(64, 0), windows(64, 1)
    clf = ModeClassifier(4, 2, hidden=8, blocks=1)
    target = torch.tensor([True, False])
    full = run_edit(Tiny(), Feat(), clf, des, und, windows(16, 0), windows(16, 1), target,
                    EditSettings(steps=60, val_every=5, lr=5e-1, batch_size=16), seed=0)
    assert full.steps_run == 60
    early = run_edit(Tiny(), Feat(), clf, des, und, windows(16, 0), windows(16, 1), target,
                     EditSettings(steps=60, val_every=5, lr=5e-1, batch_size=16, patience=1), seed=0)
    checks = [h["val_loss"] for h in early.history if h["step"] > 0]
    assert early.steps_run < 60 and early.steps_run == early.history[-1]["step"]
    assert checks[-1] >= min(checks[:-1])  # it stopped on a check that brought no new best
    assert early.best_val_loss == min(checks) and early.best_step <= early.steps_run


@pytest.mark.parametrize("patience", [None, 1, 2, 3])
def test_the_docs_replay_of_patience_is_the_loop_s_rule(patience):
    """docs/method.md's early-stopping table replays the committed edits' held-out checks
    (scripts/doc_tables/patience.replay); on any sequence it keeps the step and stops where fine_tune does."""
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "scripts"))
    from doc_tables.patience import replay

    values = [0.0, 5.0, 3.0, 3.0, 4.0, 2.0, 2.5, 6.0, 1.0, 1.0, 7.0]  # step 0 first: never a candidate; ties
    module, train_step, held_out, _ = _problem(values)
    r = fine_tune(module, train_step, held_out, steps=10, val_every=1, lr=0.1, eval_at_start=True, patience=patience)
    assert replay(r.history, patience) == (r.best_step, r.steps_run)
    assert replay([{"step": 0, "val_loss": v} if i == 0 else {"step": i, "val_loss": v} for i, v in enumerate(values)],
                  patience) == (r.best_step, r.steps_run)
