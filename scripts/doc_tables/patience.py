"""What early stopping (``edit.patience``) would have done to the committed MoRE edits, read from their own held-out
checks: every edit records the held-out editing loss at each check, and the rule of
``more_framework.training.fine_tune`` (a new best is a strictly lower value; stop once ``patience`` checks in a row
bring none; step 0, the base, is never a candidate) replays on that history exactly, so no re-run is needed to know
which checkpoint a patience would have kept and how many steps it would have run."""

from __future__ import annotations

from record_tables import ROOT, load_record, report


def replay(history: list[dict], patience: int | None) -> tuple[int, int]:
    """(the step fine_tune keeps, the step it stops at) for a recorded history under ``patience``."""
    best, kept, stop = float("inf"), None, None
    bad = 0
    for row in history:
        if row.get("step", 0) <= 0 or row.get("val_loss") is None:
            continue
        stop = row["step"]
        if row["val_loss"] < best:
            best, kept, bad = row["val_loss"], row["step"], 0
        else:
            bad += 1
        if patience is not None and bad >= patience:
            break
    return kept, stop


def full_edits() -> list[tuple[str, str, dict]]:
    """(record, task, per-seed edit) of every committed MoRE `more apply` record that ran without a patience (each
    target and training seed an edit)."""
    out = []
    for path in sorted((ROOT / "results" / "records").glob("*.json")):
        rec = load_record(path.stem)
        if rec is None or rec.get("kind") != "apply":
            continue
        rep = report(path.stem)
        spec = rep.get("spec") or {}
        if (spec.get("method") or {}).get("name", "more") != "more" \
                or (spec.get("edit") or {}).get("patience") is not None:
            continue
        for t in rep["targets"]:
            for ps in (t.get("edited") or {}).get("per_seed") or []:
                e = ps.get("edit") or {}
                if e.get("history") and e.get("best_step") is not None:
                    out.append((path.stem, rep.get("task", "?"), e))
    return out


def patience_block(patiences=(1, 2, 3, 4, 5, 6, 8)) -> str:
    """Per patience: how many of the committed edits keep the checkpoint they kept, and the steps they would run."""
    edits = full_edits()
    if not edits:
        return "No committed MoRE edit has a held-out history."
    # the replay without patience is what each run did: checked, so a rule change here cannot pass unnoticed
    wrong = [name for name, _, e in edits if replay(e["history"], None)[0] != e["best_step"]]
    if wrong:
        raise ValueError(f"the replay does not give the recorded checkpoint for {sorted(set(wrong))}")
    full = sum(replay(e["history"], None)[1] for _, _, e in edits)
    tasks = sorted({task for _, task, _ in edits})
    lines = ["| patience (held-out checks) | edits keeping their checkpoint | of which per task | steps run, share "
             "of the full edits |", "|---|---|---|---|"]
    for p in patiences:
        res = [(task, replay(e["history"], p), e["best_step"]) for _, task, e in edits]
        same = sum(kept == best for _, (kept, _), best in res)
        per = ", ".join(f"{task} {sum(k == b for t, (k, _), b in res if t == task)}/"
                        f"{sum(t == task for t, _, _ in res)}" for task in tasks)
        steps = sum(stop for _, (_, stop), _ in res)
        lines.append(f"| {p} | {same} of {len(res)} | {per} | {100 * steps / full:.0f} % |")
    records = sorted({name for name, _, _ in edits})
    return "\n".join(lines + ["", f"From {len(edits)} edits (every target and training seed) of {len(records)} "
                              "committed records, replayed on their recorded held-out checks."])
