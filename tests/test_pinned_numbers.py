"""Pinned numbers: a tiny deterministic Push-T edit with MoRE and with CPL (through ``method.name``, its step budget
and learning rate taken from the spec's ``edit`` section), compared with the values the code gave before the
method-agnostic refactor (commit 65c44b9). A change to the training, the edit, the classifier, CPL, the rollouts
or the report that moves any of these numbers fails here, so a refactor cannot change results silently.

The values hold for this environment (CPU torch of constraints/cpu.txt, two threads): held-out losses to 1e-6
relative, counts and rates exactly; the base's weights by their names, shapes and dtypes exactly and by their values'
norms to 1e-5 relative (a bitwise digest of the weights differs between CPU models, whose kernels round differently:
Intel Xeon and AMD EPYC machines give the same losses to 1e-6 but not the same bits). A deliberate change of results
updates them, and says so in its commit.
"""

import hashlib
import json
from pathlib import Path

import pytest
import torch

from more_framework.data.demos import generate_demos
from more_framework.data.episodes import save_episodes
from more_framework.engine import run_spec
from more_framework.report.model import RunReport
from more_framework.spec.loader import load_spec
from more_framework.zoo.store import ZooStore
from more_plugins.push_t.task import PushTTask

#: the tiny base these tests train into their own zoo (the shipped spec names the repository zoo's version)
TINY_BASE = "policy.checkpoint=zoo:push_t/dp-base@1"

ROOT = Path(__file__).resolve().parent.parent
TINY_DP = "{down_dims: [16, 32], diffusion_step_embed_dim: 16, n_groups: 4}"
COMMON = ["targets=[[left]]", "data.per_mode={left: 5, right: 5}", "eval.seeds=2", "eval.latency_repeats=1",
          "eval.record_rerun=false", "task.options.max_episode_steps=16", "publish.enabled=false"]
RUNS = {
    "more": ["classifier.max_epochs=2", "classifier.feature_draws=1", "edit.steps=4", "edit.val_every=2",
             "edit.gamma=1.0"],
    "cpl": ["method.name=cpl", "method.options={val_every: 2, pairs: 2, val_pairs: 4}", "edit.steps=2",
            "edit.lr=3.0e-4"],
}
#: the tiny base policy's weights, trained on 10 generated demonstrations: sha256 over the sorted names, shapes and
#: dtypes of its state dict, and the L2 norm and the sum of absolute values of its learned weights (float64)
BASE_LAYOUT = "8b0471919c285cd51f12029231a3238531138e9ccdf7212725d81b0bc5d04f76"
BASE_NORMS = {"l2": 27.05806661475699, "l1": 4140.408380406169}
#: every rollout of these runs ends in the right-hand mode, incomplete (16 steps)
ROLLOUTS = {"n": 2, "completed": 0, "completed_in_target": 0, "sr": 0.0, "tcr": 0.0, "modes": {"right": 2}}
PINNED = {
    "more": {"best_step": 4, "val_losses": [1.3424580097198486, 1.330966830253601, 1.32228422164917],
             "classifier": {"val_accuracy": 0.5652173913043478, "val_loss": 0.6992515895677649,
                            "train_accuracy": 0.6273684210526316, "best_epoch": 1}},
    "cpl": {"best_step": 2, "val_losses": [22.090240478515625, 22.011474609375]},
}


def _weights(path: Path) -> tuple[str, dict[str, float]]:
    """(digest of the state dict's names, shapes and dtypes; L2 norm and sum of |w| over its learned weights)."""
    from safetensors.torch import load_file

    sd = load_file(str(path / "model.safetensors"))
    h = hashlib.sha256()
    for k in sorted(sd):
        h.update(f"{k}:{tuple(sd[k].shape)}:{sd[k].dtype};".encode())
    # the learned weights (the normalisers' statistics, in pixels, would swamp their norms)
    values = torch.cat([sd[k].double().flatten() for k in sorted(sd) if "normalizer" not in k])
    return h.hexdigest(), {"l2": float(values.norm()), "l1": float(values.abs().sum())}


@pytest.fixture(scope="module")
def base(tmp_path_factory, train_tiny_base):
    threads = torch.get_num_threads()
    torch.set_num_threads(2)  # the pins were taken with the suite's two threads
    ws = tmp_path_factory.mktemp("pinned")
    task = PushTTask()
    eps, _ = generate_demos(task, {"left": 5, "right": 5}, seed=3)
    save_episodes(eps, ws / "demos", task="push_t", modes=list(task.modes))
    train_tiny_base("push_t_dp_base", ws, f"dataset={ws / 'demos'}", f"backbone.config={TINY_DP}",
                    "training.steps=60", "training.warmup_steps=5", "training.checkpoint_every=30", "eval.seeds=2",
                    "task.options.max_episode_steps=24")
    yield ws
    torch.set_num_threads(threads)


def _run(ws: Path, name: str) -> dict:
    spec = load_spec(ROOT / "specs/push_t.yaml", [f"zoo={ws / 'zoo'}", TINY_BASE, f"data.dataset={ws / 'demos'}", *COMMON,
                                                 *RUNS[name], f"output_dir={ws / name}"])
    res = run_spec(spec)
    rep = json.loads(res.report_json.read_text())
    # report.json is the typed report's serialisation, field for field
    assert json.dumps(RunReport.model_validate(rep).to_dict()) == json.dumps(rep)
    return rep


def _check(rep: dict, pinned: dict) -> dict:
    (t,) = rep["targets"]
    (ps,) = t["edited"]["per_seed"]
    assert {k: t["base"][k] for k in ROLLOUTS} == ROLLOUTS
    assert {k: ps[k] for k in ROLLOUTS} == ROLLOUTS
    assert t["edited"]["sr"] == ps["sr"] and t["edited"]["tcr"] == ps["tcr"]
    e = ps["edit"]
    assert e["best_step"] == pinned["best_step"]
    assert [h["val_loss"] for h in e["history"]] == pytest.approx(pinned["val_losses"], rel=1e-6, abs=0)
    assert e["best_val_loss"] == pytest.approx(min(pinned["val_losses"]), rel=1e-6, abs=0)
    return e


def test_the_tiny_base_policy_is_pinned(base):
    layout, norms = _weights(ZooStore(base / "zoo").resolve("push_t/dp-base@1").path)
    assert layout == BASE_LAYOUT
    assert norms == pytest.approx(BASE_NORMS, rel=1e-5, abs=0)


def test_a_more_edit_gives_the_pinned_numbers(base):
    rep = _run(base, "more")
    _check(rep, PINNED["more"])
    clf = rep["prepare"]["0"]["classifier"]
    for k, v in PINNED["more"]["classifier"].items():
        assert clf[k] == pytest.approx(v, rel=1e-6, abs=0), k
    assert rep["settings"]["edit"]["gamma"] == 1.0 and rep["method_settings"]["edit"]["steps"] == 4


def test_cpl_through_method_name_gives_the_pinned_numbers(base):
    rep = _run(base, "cpl")
    e = _check(rep, PINNED["cpl"])
    assert [h["step"] for h in e["history"]] == [0, 2]
    # the budget came from the spec's edit section, through CPL's own budget_from option
    s = rep["method_settings"]
    assert (s["steps"], s["lr"], s["budget_from"], s["pairs"], s["val_pairs"]) == (2, 3e-4, "edit", 2, 4)
