"""scripts/edit_path.py: SR and TCR at every held-out check of a real (tiny) MoRE edit, the edit itself unchanged."""

import json
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


def test_the_edit_path_rolls_out_the_policy_of_every_check_and_leaves_the_edit_as_it_is(tiny_push_t_ws, tmp_path):
    from test_sweep import TINY_EDIT

    from more_framework.engine import load_editing_data
    from more_framework.eval.metrics import rollout_summary
    from more_framework.eval.rollout import rollout_policy
    from more_framework.method.more import edit_policy, fit_mode_classifier
    from more_framework.resolve import resolve_spec
    from more_framework.spec.loader import load_spec

    sys.path.insert(0, str(ROOT / "scripts"))
    import edit_path

    ws = tiny_push_t_ws
    over = [f"zoo={ws / 'zoo'}", f"data.dataset={ws / 'demos'}", *TINY_EDIT, "eval.robustness={split: eval_wide}",
            "eval.seeds=3"]
    assert edit_path.main(["specs/push_t.yaml", *over, "--record", "path", "--records", str(tmp_path)]) == 0
    written = json.loads((tmp_path / "path.json").read_text())
    assert written["kind"] == "edit_path"
    rec = written["report"]
    with pytest.raises(Exception, match="exists"):  # refused before any work
        edit_path.main(["specs/push_t.yaml", *over, "--record", "path", "--records", str(tmp_path)])
    (t,) = rec["targets"]
    steps = [row["step"] for row in t["path"]]
    assert steps == [0, 2, 4]  # step 0 (the base) and every val_every = 2 of 4 steps
    assert rec["code"]["sha256"] and rec["eval"] == {"split": "eval", "starts": 3, "wide_split": "eval_wide",
                                                     "wide_starts": 3}
    # step 0 is the base policy: its rates are the base's own rollouts from those starts with that sampling seed
    spec = load_spec(ROOT / "specs/push_t.yaml", over)
    r = resolve_spec(spec)
    base = r.load_base()
    eps = rollout_policy(r.task, base, list(range(spec.eval.seed_start, spec.eval.seed_start + 3)), split="eval",
                         sample_seed=0)
    want = rollout_summary([e.success for e in eps], [r.task.geometry_mode(e) for e in eps], ("left",))
    assert t["path"][0]["eval"] == want
    # the edit is the one `more apply` makes: the same held-out losses and the same kept checkpoint without observer
    data = load_editing_data(r, spec, base)
    clf = fit_mode_classifier(r.extractor, base, data, spec.classifier, seed=0)
    plain = edit_policy(base, r.extractor, clf.classifier, data, ("left",), spec.edit, seed=0)
    assert [h["val_loss"] for h in plain.history if "val_loss" in h] == pytest.approx(
        [row["val_loss"] for row in t["path"]], rel=1e-6)
    assert plain.best_step == t["best_step"]
    md = edit_path.markdown(rec)
    assert md.count("\n| ") == 3 + 1 and f"| **{t['best_step']}** |" in md  # header + 3 checks; the kept one bold
    import record_tables

    assert record_tables.rate(1, 2, digits=0) == "50 (9-91)" and record_tables.rate(0, 0) == "-"
