"""Which of Push-T's wider starts an edit fails on, and how: the base, each edited policy and the expert held to each
mode, rolled out from the same wider starts.

For one training seed of a Push-T spec (MoRE), the classifier is fitted and the edit toward each target runs as
``more apply`` runs it. The base, every edited policy and the scripted expert of each mode are then rolled out from
``--starts`` resets of the spec's wider split (``eval.robustness``, from its seed start: the evaluation's wider starts
and more after them), the policies with the sampling seed of the training seed. Per start the record keeps the T's
offset from the symmetric pose, and per rollout its outcome, geometry mode, length and the T's coverage of the goal
at its last recorded state, one step before the end (gym-pusht's own measure, recomputed from that state). Nothing
is chosen from it: it is a diagnostic of where the competence goes (docs/method.md).

    python scripts/push_t_wide_failures.py specs/push_t.yaml --record diag_push_t_wide_failures [--starts 200]

Writes ``results/records/<record>.json``; ``scripts/results_table.py`` renders its tables in docs/method.md.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from diagnostic_run import check_record, parser, prepare, write  # noqa: E402
from record_tables import rate  # noqa: E402  (scripts/, the script's own folder)

from more_framework.engine import load_editing_data, loaded_checkpoints  # noqa: E402
from more_framework.eval.rollout import rollout_policy, run_expert  # noqa: E402
from more_framework.method.more import edit_policy, fit_mode_classifier  # noqa: E402

#: gym-pusht's success threshold on the coverage (``PushTEnv.success_threshold``)
SUCCESS_COVERAGE = 0.95
#: the kind of its records
KIND = "wide_failures"
#: the records ``markdown`` renders in docs/method.md (``scripts/results_table.py``)
RECORDS = ["diag_push_t_wide_failures"]


def final_coverage(env, state: np.ndarray) -> float:
    """The T's coverage of the goal (gym-pusht's measure) at a raw state ``[agent xy, block xy, angle]``."""
    env.reset(options={"agent": state[:2], "block": state[2:5]})
    return env.coverage()


def outcome(task, env, episode) -> dict:
    """Outcome, geometry mode, length and the coverage at the last recorded state (before the last action)."""
    return {"success": bool(episode.success), "mode": task.geometry_mode(episode), "length": len(episode),
            "coverage": final_coverage(env, np.asarray(episode.states[-1], dtype=float))}


def wide_failures(spec_path: str, overrides: list[str], seed: int, starts: int) -> dict:
    from more_plugins.push_t import geometry as G

    d = prepare(spec_path, overrides, "this diagnostic", task="push_t")
    spec, r = d.spec, d.resolved
    split = spec.eval.robustness.split
    seed_start = spec.eval.robustness.seed_start
    seeds = list(range(seed_start, seed_start + starts))
    env = r.task.make_env(split=split)
    rows = []
    for s in seeds:
        obs, _ = env.reset(seed=s)
        st = np.asarray(obs["state"], dtype=float)
        off = st[2:5] - G.EVAL_BLOCK
        rows.append({"seed": s, "agent": [float(v) for v in st[:2]],
                     "t_offset": [float(off[0]), float(off[1]), float(off[2])], "rollouts": {}})

    def add(label: str, episodes):
        for row, ep in zip(rows, episodes):
            row["rollouts"][label] = outcome(r.task, env, ep)

    base = r.load_base()
    add("base", rollout_policy(r.task, base, seeds, split=split, sample_seed=seed, description="base (wide)"))
    for mode in r.task.modes:
        add(f"expert:{mode}", [run_expert(r.task, mode, s, split=split) for s in seeds])
    data = load_editing_data(r, spec, base)
    clf = fit_mode_classifier(r.extractor, base, data, spec.classifier, seed=seed)
    targets = []
    for target in spec.target_sets():
        res = edit_policy(base, r.extractor, clf.classifier, data, target, spec.edit, seed=seed)
        label = "edited:" + "+".join(target)
        add(label, rollout_policy(r.task, res.policy, seeds, split=split, sample_seed=seed,
                                  description=f"{label} (wide)"))
        targets.append({"target": list(target), "label": label, "best_step": res.best_step})
    env.close()
    return {"training_seed": seed, "task": r.task.name, "base": r.base_ref, "loaded": loaded_checkpoints(r),
            "editing_data": data.summary, "split": split, "seed_start": seed_start, "starts": starts,
            "success_coverage": SUCCESS_COVERAGE, "max_episode_steps": r.task.max_episode_steps,
            "targets": targets, "modes": list(r.task.modes), "rows": rows, **d.provenance()}


def main(argv: list[str] | None = None) -> int:
    ap = parser(__doc__.splitlines()[0])
    ap.add_argument("--starts", type=int, default=200, help="wider starts, from the split's seed start")
    a = ap.parse_args(argv)
    if a.starts < 1:
        raise SystemExit("--starts must be at least 1")
    check_record(KIND, a)  # before any work
    rec = wide_failures(a.spec, a.overrides, a.seed, a.starts)
    write(KIND, rec, a)
    print(markdown(rec))
    return 0


# ------------------------------------------------------------------------------------------------ the tables
def _rate(rows: list[dict], label: str) -> str:
    return rate(sum(bool(row["rollouts"][label]["success"]) for row in rows), len(rows), digits=0)


def groups(rec: dict, target: str) -> list[tuple[str, list[dict]]]:
    """The starts split by what the base did there: completed in the target's mode, completed in another mode,
    failed; and by the sign of the T's angular offset."""
    rows = rec["rows"]

    def base(row):
        return row["rollouts"]["base"]

    return [("all", rows),
            (f"base completed, in {target}", [w for w in rows if base(w)["success"] and base(w)["mode"] == target]),
            (f"base completed, not in {target}",
             [w for w in rows if base(w)["success"] and base(w)["mode"] != target]),
            ("base failed", [w for w in rows if not base(w)["success"]]),
            ("T angle offset > 0 (raw coordinates)", [w for w in rows if w["t_offset"][2] > 0]),
            ("T angle offset <= 0", [w for w in rows if w["t_offset"][2] <= 0])]


def _coverage(rows: list[dict], label: str) -> str:
    failed = [row["rollouts"][label]["coverage"] for row in rows if not row["rollouts"][label]["success"]]
    if not failed:
        return "none failed"
    return (f"{len(failed)}: median {np.median(failed):.2f}, {sum(c >= 0.8 for c in failed)} at >= 0.80")


def markdown(rec: dict) -> str:
    """Per target: the edited policy's, the base's and the target-mode expert's success from the same wider starts,
    by what the base did there and by the T's offset; and how far the failed rollouts got."""
    out = [f"Training seed {rec['training_seed']}, base {rec['base']}; {rec['starts']} starts of `{rec['split']}` "
           f"from reset seed {rec['seed_start']} (success: coverage > {rec['success_coverage']} within "
           f"{rec['max_episode_steps']} steps; every failure is a timeout). Command: `python "
           f"scripts/push_t_wide_failures.py {rec['spec_path']} {' '.join(rec['overrides'])} --record NAME --starts "
           f"{rec['starts']}`.".replace("  ", " ")]
    for t in rec["targets"]:
        (mode,) = t["target"] if len(t["target"]) == 1 else (None,)
        label = t["label"]
        expert = f"expert:{mode}" if mode else None
        out += ["", f"Target {'+'.join(t['target'])} (kept step {t['best_step']}): success in % (95 % CI).", "",
                "| starts | n | base | edited | edited in the target mode | expert held to the target mode | "
                "failed base rollouts: coverage at the end | failed edited rollouts: coverage at the end |",
                "|---|---|---|---|---|---|---|---|"]
        for name, rows in groups(rec, mode or "+".join(t["target"])):
            in_target = [w for w in rows if w["rollouts"][label]["success"]
                         and w["rollouts"][label]["mode"] in t["target"]]
            out.append(f"| {name} | {len(rows)} | {_rate(rows, 'base')} | {_rate(rows, label)} | "
                       f"{rate(len(in_target), len(rows), digits=0)} | {_rate(rows, expert) if expert else '-'} | "
                       f"{_coverage(rows, 'base')} | {_coverage(rows, label)} |")
    return "\n".join(out + ["", summary(rec)])


def summary(rec: dict) -> str:
    """The pooled reading of the tables: how the edited policies' success compares with the base's and the
    experts', and how far their failed rollouts got."""
    rows, labels = rec["rows"], [t["label"] for t in rec["targets"]]
    n = len(rows) * len(labels)
    ok = sum(row["rollouts"][lab]["success"] for row in rows for lab in labels)
    base_ok = sum(row["rollouts"]["base"]["success"] for row in rows)
    failed = [row["rollouts"][lab]["coverage"] for row in rows for lab in labels if not row["rollouts"][lab]["success"]]
    same = [(row, lab) for row in rows for lab, t in zip(labels, rec["targets"])
            if row["rollouts"]["base"]["success"] and row["rollouts"]["base"]["mode"] in t["target"]]
    same_ok = sum(row["rollouts"][lab]["success"] for row, lab in same)
    experts = [(row, f"expert:{t['target'][0]}") for row in rows for t in rec["targets"] if len(t["target"]) == 1]
    exp_ok = sum(row["rollouts"][e]["success"] for row, e in experts)
    parts = [f"Pooled over the {len(labels)} targets: the edited policies completed {rate(ok, n, digits=0)} % of "
             f"their rollouts, the base {rate(base_ok, len(rows), digits=0)} %"]
    if experts:
        parts.append(f"and the expert held to each target mode {rate(exp_ok, len(experts), digits=0)} %")
    text = ", ".join(parts) + "."
    if same:
        text += (f" From the starts where the base completed the task in the target's own mode, the edited policy "
                 f"completed {rate(same_ok, len(same), digits=0)} %.")
    if failed:
        text += (f" Of the edited policies' {len(failed)} failed rollouts, {sum(c >= 0.8 for c in failed)} ended with "
                 f"the T covering at least 80 % of the goal (median {np.median(failed):.2f}; success needs more "
                 f"than {rec['success_coverage']:.2f}).")
    return text


if __name__ == "__main__":
    sys.exit(main())
