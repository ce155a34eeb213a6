"""`more tune`: MoRE's edit settings chosen from held-out editing data only.

The rule on hand-made scores; the held-out scores on the bimodal toy (the base scored against itself is exactly
neutral, an edit raises the redirect score, a step too small to matter does not); the grid's errors; and a tiny
`more tune` on Push-T that writes a record whose choice is the rule applied to its own scores, without one
closed-loop rollout."""

import json
from pathlib import Path
from types import SimpleNamespace

import pytest
import torch
import yaml
from test_more_synthetic import make_windows

from more_framework.method.classifier import train_classifier
from more_framework.method.edit import EditSettings, run_edit
from more_framework.method.held_out import held_out_scores
from more_framework.method.losses import target_mask
from more_framework.method.more import cache_features
from more_framework.spec.loader import SpecError
from more_framework.sweep.schema import grid_points
from more_framework.tune.run import parse_grid
from more_framework.tune.select import choose, summarise_candidate
from more_plugins.diffusion_policy.features import DPActionReconstruction


def _s(r, c, r0=0.2):
    return {"redirected": r, "retain_ratio": c, "redirected_base": r0}


def test_the_rule_keeps_the_candidates_near_the_largest_redirect_and_picks_the_least_competence_loss():
    cands = [_s(0.30, 1.05), _s(0.60, 1.30), _s(0.57, 1.12), _s(0.40, 1.01)]
    c = choose(cands, share=0.9)
    assert c.threshold == pytest.approx(0.2 + 0.9 * 0.4)
    assert c.eligible == (1, 2) and c.index == 2  # 0.30 and 0.40 redirect too little; 1.12 < 1.30
    assert choose(cands, share=1.0).index == 1  # only the largest redirect
    assert choose([_s(0.5, 1.1), _s(0.5, 1.1)]).index == 0  # a tie goes to the first in the grid
    with pytest.raises(ValueError, match="share"):
        choose(cands, share=0)
    # no candidate redirects more than the base (a too-short edit): the one that redirects most is eligible
    worse = [{"redirected": 0.15, "retain_ratio": 1.0, "redirected_base": 0.2},
             {"redirected": 0.18, "retain_ratio": 1.1, "redirected_base": 0.2}]
    c = choose(worse)
    assert c.eligible == (1,) and c.index == 1 and c.threshold == pytest.approx(0.18)
    rows = [{"redirected": 0.4, "retain_ratio": 1.2, "redirected_base": 0.1},
            {"redirected": 0.6, "retain_ratio": 1.0, "redirected_base": 0.3}]
    assert summarise_candidate(rows) == pytest.approx({"redirected": 0.5, "retain_ratio": 1.1,
                                                       "redirected_base": 0.2})


def test_a_grid_names_edit_fields_and_lists_values():
    g = parse_grid(["edit.gamma=0.005,0.02", "edit.anchor=[0, 1.5]"])
    assert g == {"edit.gamma": [0.005, 0.02], "edit.anchor": [0, 1.5]}
    assert grid_points(g) == [{"edit.gamma": 0.005, "edit.anchor": 0}, {"edit.gamma": 0.005, "edit.anchor": 1.5},
                             {"edit.gamma": 0.02, "edit.anchor": 0}, {"edit.gamma": 0.02, "edit.anchor": 1.5}]
    with pytest.raises(SpecError) as e:
        parse_grid(["classifier.lr=1e-3", "edit.gamma", "edit.tau=0.5", "edit.tau=0.7"])
    msg = str(e.value)
    assert "classifier.lr: only fields of the edit section" in msg
    assert "'edit.gamma': expected FIELD=V1,V2" in msg and "edit.tau: given twice" in msg
    with pytest.raises(SpecError, match="no grid"):
        parse_grid([])


@pytest.fixture(scope="module")
def toy(bimodal_policy):
    pol = bimodal_policy
    fx = DPActionReconstruction()
    tr, va = make_windows(1024, 1), make_windows(256, 2)
    x, y = cache_features(fx, pol, tr, draws=2, seed=0)
    xv, yv = cache_features(fx, pol, va, draws=2, seed=1)
    clf = train_classifier(x, y, xv, yv, 2, max_epochs=15, seed=0).classifier
    data = SimpleNamespace(modes=["up", "down"], train=tr, val=va,
                           split_by_target=lambda target, part: _split(tr if part == "train" else va, target))
    return pol, fx, clf, data


def _split(w, target):
    des = w.mode == (0 if target == ("up",) else 1)
    return w.subset(des), w.subset(~des)


def test_held_out_scores_see_the_edit_and_nothing_else(toy):
    pol, fx, clf, data = toy
    same = held_out_scores(pol, pol, fx, clf, data, ("up",), seed=3, draws=2)
    assert same["redirected"] == same["redirected_base"] and same["kept"] == same["kept_base"]
    assert same["retain_ratio"] == 1.0  # the same noise for both: the base against itself is exactly neutral
    assert same["undesired_windows"] + same["desired_windows"] == 256
    assert 0.1 < same["redirected_base"] < 0.6  # the mixed base: most down windows are classified down

    def edit(**kw):
        s = EditSettings(**{"gamma": 0.05, "tau": 0.5, "steps": 120, "lr": 1e-3, "batch_size": 128, "val_every": 20,
                            **kw})
        des, und = data.split_by_target(("up",), "train")
        vdes, vund = data.split_by_target(("up",), "val")
        res = run_edit(pol, fx, clf, des, und, vdes, vund, target_mask([0], 2), s, seed=0)
        return held_out_scores(res.policy, pol, fx, clf, data, ("up",), seed=3, draws=2)

    full, nudge = edit(), edit(steps=1, val_every=1, lr=1e-7)
    assert full["redirected_base"] == same["redirected_base"]  # the base's scores do not depend on the edit
    assert full["redirected"] > full["redirected_base"] + 0.3
    # one step of lr 1e-7 barely moves the weights, and the scores barely move
    assert abs(nudge["redirected"] - nudge["redirected_base"]) < 0.02 and nudge["retain_ratio"] == pytest.approx(1, abs=0.01)
    assert full["kept"] > 0.8  # the desired windows stay in the desired mode


def test_tune_writes_a_record_whose_choice_is_the_rule_on_its_scores_without_a_rollout(tiny_push_t_ws, tmp_path,
                                                                                       monkeypatch):
    from test_sweep import TINY_EDIT, _cli

    import more_framework.engine as engine
    import more_framework.eval.rollout as rollout

    def no_rollouts(*a, **k):
        raise AssertionError("more tune ran a closed-loop rollout")

    monkeypatch.setattr(engine, "rollout_policy", no_rollouts)
    monkeypatch.setattr(rollout, "rollout_policy", no_rollouts)
    import more_framework.records as records_mod

    records = tmp_path / "records"
    monkeypatch.setattr(records_mod, "records_dir", lambda root=None: records if root is None else Path(root))
    ws = tiny_push_t_ws
    over = [f"zoo={ws / 'zoo'}", f"data.dataset={ws / 'demos'}", *TINY_EDIT, "targets=[[left], [right]]",
            f"output_dir={tmp_path / 'out'}"]
    code, out = _cli("tune", "specs/push_t.yaml", *over, "--grid", "edit.gamma=0,0.5", "--grid", "edit.lr=1e-3",
                     "--record", "tune_tiny")
    assert code == 0, out
    rec = json.loads((records / "tune_tiny.json").read_text())
    rep = rec["report"]
    assert rec["kind"] == "tune" and rep["grid"] == {"edit.gamma": [0, 0.5], "edit.lr": [0.001]}
    assert [c["settings"] for c in rep["candidates"]] == [{"edit.gamma": 0, "edit.lr": 0.001},
                                                         {"edit.gamma": 0.5, "edit.lr": 0.001}]
    assert all(len(c["per_target"]) == 2 for c in rep["candidates"])  # both targets, one training seed
    summaries = [summarise_candidate(c["per_target"]) for c in rep["candidates"]]
    assert rep["chosen"]["index"] == choose(summaries, rep["rule"]["share"]).index
    assert rep["chosen"]["overrides"] == [f"{k}={yaml.safe_dump(v).splitlines()[0]}"
                                          for k, v in rep["chosen"]["settings"].items()]
    assert f"CHOSEN={' '.join(rep['chosen']['overrides'])}" in out
    assert rep["code"]["git_commit"] and rep["loaded"] and rep["spec"]["edit"]["gamma"] == 0.02
    # the base's scores are the same for every candidate (the same held-out noise)
    base = {(tuple(x["target"]), x["redirected_base"], x["retain_loss_base"]) for c in rep["candidates"]
            for x in c["per_target"]}
    assert len(base) == 2
    # a second run refuses to replace the record before any work
    code, out = _cli("tune", "specs/push_t.yaml", *over, "--grid", "edit.gamma=0", "--record", "tune_tiny")
    assert code != 0 and "exists" in out


def test_tune_can_score_the_redirect_at_the_initial_states(tiny_push_t_ws, tmp_path):
    """``--score initial``: R is the share of sampled chunks at the held-out initial states put in S (a share of
    16 draws per held-out episode), the windows' view kept beside it; the rule and the record say which."""
    from test_sweep import TINY_EDIT

    from more_framework.tune.run import run_tune

    ws = tiny_push_t_ws
    over = [f"zoo={ws / 'zoo'}", f"data.dataset={ws / 'demos'}", *TINY_EDIT, f"output_dir={tmp_path / 'out'}"]
    root = Path(__file__).resolve().parent.parent
    rep = run_tune(root / "specs/push_t.yaml", over, {"edit.gamma": [0, 0.5]}, score="initial")
    assert rep["rule"]["score"] == "initial"
    episodes = sum(rep["editing_data"]["val_episodes"].values())
    for c in rep["candidates"]:
        for x in c["per_target"]:
            assert 0.0 <= x["redirected"] <= 1.0 and 0.0 <= x["redirected_windows"] <= 1.0
            # a mean over the held-out episodes of shares of 16 draws each
            k = x["redirected"] * episodes * 16
            assert abs(k - round(k)) < 1e-6, x
    # the base is scored with the same noise for every candidate
    assert len({x["redirected_base"] for c in rep["candidates"] for x in c["per_target"]}) == 1
    summaries = [summarise_candidate(c["per_target"]) for c in rep["candidates"]]
    assert rep["chosen"]["index"] == choose(summaries, rep["rule"]["share"]).index
    with pytest.raises(ValueError, match="unknown redirect score 'nope'; scores: windows, initial"):
        run_tune(root / "specs/push_t.yaml", over, {"edit.gamma": [0]}, score="nope")


def test_tune_refuses_a_bad_candidate_before_any_work(monkeypatch):
    from test_sweep import _cli

    import more_framework.tune.run as run

    monkeypatch.setattr(run, "resolve_spec", lambda *a, **k: (_ for _ in ()).throw(AssertionError("resolved")))
    code, out = _cli("tune", "specs/push_t.yaml", "--grid", "edit.gamma=0.01,-1")
    assert code != 0 and "edit.gamma" in out and "-1" in out
    code, out = _cli("tune", "specs/push_t.yaml", "method.name=cpl", "--grid", "edit.gamma=0.01")
    assert code != 0 and "method.name=more" in out
    code, out = _cli("tune", "specs/push_t.yaml", "edit.anchor=1", "edit.anchor_rollouts={count: 10}", "--grid",
                     "edit.gamma=0.01")
    assert code != 0 and "edit.anchor_rollouts" in out and "runs the simulato" in out


def test_a_grid_over_the_interpolation_runs_each_edit_once_and_scores_its_interpolated_copies(tiny_push_t_ws,
                                                                                              tmp_path, monkeypatch):
    """Candidates that differ only by edit.interpolate share one edit (run without it); each is scored on its own
    interpolated copy, whose weights lie on the line from the base at the candidate's factor."""
    from test_sweep import TINY_EDIT

    import more_framework.tune.run as run

    calls, policies = [], {}
    real_edit, real_scores = run.edit_policy, run.held_out_scores

    def counting_edit(base, extractor, classifier, data, target, cfg, seed=0, **kw):
        calls.append((tuple(target), cfg.interpolate, cfg.gamma))
        return real_edit(base, extractor, classifier, data, target, cfg, seed=seed, **kw)

    def keeping_scores(policy, base, *a, **k):
        policies.setdefault(id(policy), (policy, base))
        return real_scores(policy, base, *a, **k)

    monkeypatch.setattr(run, "edit_policy", counting_edit)
    monkeypatch.setattr(run, "held_out_scores", keeping_scores)
    ws = tiny_push_t_ws
    over = [f"zoo={ws / 'zoo'}", f"data.dataset={ws / 'demos'}", *TINY_EDIT, "targets=[[left]]",
            f"output_dir={tmp_path / 'out'}"]
    root = Path(__file__).resolve().parent.parent
    # the factor is the grid's first axis: the candidates run grouped by gamma, so each edit is made once and
    # dropped after its last factor
    rep = run.run_tune(root / "specs/push_t.yaml", over, {"edit.interpolate": [0.5, 1.0], "edit.gamma": [0.02, 0.1]})
    assert calls == [(("left",), None, 0.02), (("left",), None, 0.1)]
    assert [c["settings"] for c in rep["candidates"]] == [  # reported in the grid's order
        {"edit.interpolate": f, "edit.gamma": g} for f in (0.5, 1.0) for g in (0.02, 0.1)]
    (p_half, base), (p_full, _) = list(policies.values())[:2]  # gamma 0.02 at 0.5, then at 1.0
    b, h, f = (dict(m.named_parameters()) for m in (base, p_half, p_full))
    assert any(not torch.equal(b[k], f[k]) for k in b)
    for k in b:
        torch.testing.assert_close(h[k], b[k].lerp(f[k], 0.5), rtol=0, atol=1e-6)
    # the shared edit's copy scores as the separate edit at that factor does (interpolated inside the edit)
    calls.clear()
    alone = run.run_tune(root / "specs/push_t.yaml", [*over, "edit.interpolate=0.5"], {"edit.gamma": [0.02]})
    assert calls == [(("left",), 0.5, 0.02)]
    shared, own = rep["candidates"][0]["per_target"][0], alone["candidates"][0]["per_target"][0]
    for key in ("redirected", "redirected_base", "retain_ratio"):
        assert shared[key] == pytest.approx(own[key], rel=1e-5), key
