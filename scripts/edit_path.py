"""Where along a MoRE edit the competence on the wider starts goes: SR and TCR at every held-out check of the edit.

For one training seed of a spec (MoRE), the classifier is fitted and the edit toward each target runs as
``more apply`` runs it; at each of the edit's held-out checks (every ``edit.val_every`` steps and step 0, the base)
the policy of that moment is rolled out from the evaluation's starts (``eval.split``) and from the wider starts
(``eval.robustness``), with the sampling seed of the training seed. The edit itself is unchanged by this: the
rollouts take no part in it or in the choice of its checkpoint, which stays the lowest held-out editing loss. It is
a diagnostic, to see the trade-off along the path; nothing is chosen from it.

    python scripts/edit_path.py specs/push_t.yaml --record diag_push_t_edit_path [OVERRIDES ...]

Writes ``results/records/<record>.json`` (the code fingerprint and the resolved spec taken before any work);
``scripts/results_table.py`` renders its table in docs/method.md.
"""

from __future__ import annotations

import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from diagnostic_run import check_record, parser, prepare, write  # noqa: E402
from record_tables import rate  # noqa: E402  (scripts/, the script's own folder)

from more_framework.engine import load_editing_data, loaded_checkpoints, robust_seeds  # noqa: E402
from more_framework.eval.metrics import rollout_summary  # noqa: E402
from more_framework.eval.rollout import rollout_policy  # noqa: E402
from more_framework.method.more import edit_policy, fit_mode_classifier  # noqa: E402

#: the kind of its records
KIND = "edit_path"


def rates(task, policy, seeds: list[int], split: str, sample_seed: int, target: tuple[str, ...]) -> dict:
    eps = rollout_policy(task, policy, seeds, split=split, sample_seed=sample_seed, description=f"path ({split})")
    modes = [task.geometry_mode(e) for e in eps]
    return rollout_summary([e.success for e in eps], modes, target)


def edit_path(spec_path: str, overrides: list[str], seed: int) -> dict:
    d = prepare(spec_path, overrides, "the edit path")
    spec, r = d.spec, d.resolved
    base = r.load_base()
    data = load_editing_data(r, spec, base)
    clf = fit_mode_classifier(r.extractor, base, data, spec.classifier, seed=seed)
    narrow = list(range(spec.eval.seed_start, spec.eval.seed_start + spec.eval.seeds))
    wide = robust_seeds(spec)
    targets = []
    for target in spec.target_sets():
        path: list[dict] = []

        def observe(policy, target=target, path=path):
            path.append({"eval": rates(r.task, policy, narrow, spec.eval.split, seed, target),
                         "wide": rates(r.task, policy, wide, spec.eval.robustness.split, seed, target)})

        res = edit_policy(base, r.extractor, clf.classifier, data, target, spec.edit, seed=seed, observe=observe)
        checks = [h for h in res.history if "val_loss" in h]
        if len(checks) != len(path):
            raise RuntimeError(f"{len(checks)} held-out checks but {len(path)} observations")
        rows = [{"step": h["step"], "val_loss": h["val_loss"], "val_retain": h.get("val_retain"),
                 "val_redirect": h.get("val_redirect"), **p} for h, p in zip(checks, path)]
        targets.append({"target": list(target), "best_step": res.best_step, "steps_run": res.steps_run,
                        "path": rows})
    return {"training_seed": seed, "task": r.task.name, "base": r.base_ref, "loaded": loaded_checkpoints(r),
            "editing_data": data.summary,
            "classifier": {"val_accuracy": clf.val_accuracy, "best_epoch": clf.best_epoch},
            "eval": {"split": spec.eval.split, "starts": len(narrow), "wide_split": spec.eval.robustness.split,
                     "wide_starts": len(wide)},
            "targets": targets, **d.provenance()}


def main(argv: list[str] | None = None) -> int:
    a = parser(__doc__.splitlines()[0]).parse_args(argv)
    check_record(KIND, a)  # before any work
    rec = edit_path(a.spec, a.overrides, a.seed)
    write(KIND, rec, a)
    for t in rec["targets"]:
        for row in t["path"]:
            e, w = row["eval"], row["wide"]
            print(f"{'+'.join(t['target'])} step {row['step']:>4}: held-out {row['val_loss']:.4f}  eval SR "
                  f"{e['sr']:.1f} TCR {e['tcr']:.1f}  wide SR {w['sr']:.1f} TCR {w['tcr']:.1f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())


#: the records ``markdown`` renders in docs/method.md (``scripts/results_table.py``)
RECORDS = ["diag_push_t_edit_path"]


def markdown(rec: dict) -> str:
    """One table per target: at every held-out check, the held-out editing loss (the kept step in bold) and SR / TCR
    from the evaluation's starts and from the wider starts, with their 95 % intervals."""
    e = rec["eval"]
    out = [f"Training seed {rec['training_seed']}, base {rec['base']}; {e['starts']} starts of `{e['split']}` and "
           f"{e['wide_starts']} of `{e['wide_split']}` at every check. Command: `python scripts/edit_path.py "
           f"{rec['spec_path']} {' '.join(rec['overrides'])} --record NAME`.".replace("  ", " ")]
    for t in rec["targets"]:
        tcr = [100 * row["wide"]["completed"] / row["wide"]["n"] for row in t["path"]]
        later = tcr[2:]
        summary = (f" Wider-start TCR: the base {tcr[0]:.0f}, the first check {tcr[1]:.0f}"
                   + (f", the later checks {sum(later) / len(later):.1f} on average ({min(later):.0f}-{max(later):.0f})"
                      if later else "") + ".") if len(tcr) > 1 else ""
        out += ["", f"Target {'+'.join(t['target'])} (kept: step {t['best_step']}).{summary}", "",
                "| step | held-out editing loss | eval SR | eval TCR | wider SR | wider TCR | wider: completed per mode |",
                "|---|---|---|---|---|---|---|"]
        for row in t["path"]:
            ev, w = row["eval"], row["wide"]
            step = f"**{row['step']}**" if row["step"] == t["best_step"] else str(row["step"])
            done = ", ".join(f"{m} {n}" for m, n in sorted(w.get("modes_completed", {}).items())) or "none"
            cells = [rate(ev["completed_in_target"], ev["n"], digits=0), rate(ev["completed"], ev["n"], digits=0),
                     rate(w["completed_in_target"], w["n"], digits=0), rate(w["completed"], w["n"], digits=0)]
            out.append(f"| {step} | {row['val_loss']:.4f} | {' | '.join(cells)} | {done} |")
    return "\n".join(out)
