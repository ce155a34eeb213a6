"""scripts/push_t_wide_failures.py: the base, the edited policy and the experts from the same wider starts."""

import json
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "scripts"))


def test_coverage_is_gym_pushts_measure_at_the_given_state():
    import push_t_wide_failures as wf

    from more_plugins.push_t import geometry as G
    from more_plugins.push_t.env import PushTBenchmarkEnv

    env = PushTBenchmarkEnv("eval_wide")
    at_goal = wf.final_coverage(env, np.r_[100.0, 100.0, G.GOAL_POSE])
    start = wf.final_coverage(env, np.r_[G.EVAL_AGENT, G.EVAL_BLOCK])
    env.close()
    assert at_goal == pytest.approx(1.0, abs=1e-3)
    assert 0.0 <= start < 0.5  # the symmetric start is far from the goal


def test_the_record_holds_every_start_and_policy_and_renders_by_the_bases_outcome(tiny_push_t_ws, tmp_path):
    import push_t_wide_failures as wf
    from test_sweep import TINY_EDIT

    from more_framework.eval.rollout import run_expert
    from more_plugins.push_t.task import PushTTask

    ws = tiny_push_t_ws
    over = [f"zoo={ws / 'zoo'}", f"data.dataset={ws / 'demos'}", *TINY_EDIT, "eval.robustness={split: eval_wide}",
            "task.options.max_episode_steps=40"]
    args = ["specs/push_t.yaml", *over, "--record", "wf", "--records", str(tmp_path), "--starts", "3"]
    assert wf.main(args) == 0
    written = json.loads((tmp_path / "wf.json").read_text())
    assert written["kind"] == "wide_failures"
    with pytest.raises(Exception, match="exists"):  # refused before any work
        wf.main(args)
    rec = written["report"]
    assert [row["seed"] for row in rec["rows"]] == [300000, 300001, 300002]
    assert [t["label"] for t in rec["targets"]] == ["edited:left"]
    for row in rec["rows"]:
        assert set(row["rollouts"]) == {"base", "expert:left", "expert:right", "edited:left"}
        assert all(0.0 <= o["coverage"] <= 1.0 and 1 <= o["length"] <= 40 for o in row["rollouts"].values())
        assert max(abs(row["t_offset"][0]), abs(row["t_offset"][1])) <= 5 and abs(row["t_offset"][2]) <= 0.05
    # the expert's rollouts are the task's expert from those very resets
    task = PushTTask(max_episode_steps=40)
    ep = run_expert(task, "right", 300001, split="eval_wide")
    assert rec["rows"][1]["rollouts"]["expert:right"]["length"] == len(ep)
    md = wf.markdown(rec)
    assert "| all | 3 |" in md and "| base failed |" in md
    groups = dict(wf.groups(rec, "left"))
    base_groups = [groups[k] for k in groups if k.startswith("base ")]
    assert sum(len(g) for g in base_groups) == 3  # every start in exactly one of the base's outcomes
