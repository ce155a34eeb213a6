"""Agreement of the ``learned`` labeler with the ``geometry`` labeler on held-out demonstrations.

For each task with a demonstration set on disk, the learned labeler is trained on the first ``--per-mode``
annotated episodes of each mode (the small hand-annotated subset a user would provide); every other episode is
held out: its stored annotation is hidden, the learned labeler labels it (or abstains below its confidence
threshold), and the label is compared with the task's geometry rule on the same trajectory.

    python scripts/labeler_agreement.py                  # every dataset on disk; one record per task
    python scripts/labeler_agreement.py --per-mode 5 --no-record

Each task's result is written to ``results/records/labeler_agreement_<task>.json``; ``scripts/results_table.py``
builds the table of docs/results.md from those records.
"""

from __future__ import annotations

import argparse
import copy
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from more_framework.data.episodes import load_episodes  # noqa: E402
from more_framework.plugin_api.manager import default_registry  # noqa: E402
from more_framework.records import check_writable, write_record  # noqa: E402
from more_framework.zoo.provenance import code_fingerprint, dataset_fingerprint, environment_info  # noqa: E402

DATASETS = {"push_t": "datasets/push_t/demos", "push_wall": "datasets/push_wall/demos",
            "push_pillars": "datasets/push_pillars/demos", "knife_handover": "datasets/knife_handover/demos"}


def agreement(task_name: str, dataset: Path, per_mode: int, threshold: float) -> dict:
    reg = default_registry()
    task = reg.create("task", task_name)
    started = time.strftime("%Y-%m-%dT%H:%M:%S%z")
    code = code_fingerprint([task, reg.create("labeler", "learned"), reg.create("labeler", "geometry")])
    t0 = time.time()
    episodes, _ = load_episodes(dataset)
    count: dict[str, int] = {}
    annotated, held_out = [], []
    for e in episodes:
        if e.annotation in task.modes and count.get(e.annotation, 0) < per_mode:
            count[e.annotation] = count.get(e.annotation, 0) + 1
            annotated.append(e)
        else:
            h = copy.copy(e)
            h.annotation = None  # the learned labeler must not see held-out labels
            held_out.append(h)
    learned = reg.create("labeler", "learned", {"per_mode": per_mode, "threshold": threshold})
    # label the annotated subset and the held-out episodes together: the annotated ones train the classifier
    labels = learned.label(annotated + held_out, task)[len(annotated):]
    truth = reg.create("labeler", "geometry").label(held_out, task)
    pairs = [(a, b) for a, b in zip(labels, truth) if a is not None and b is not None]
    return {
        "task": task_name, "dataset": str(dataset.relative_to(ROOT) if dataset.is_relative_to(ROOT) else dataset),
        "annotated_per_mode": count, "held_out": len(held_out),
        "labeled": sum(a is not None for a in labels), "abstained": sum(a is None for a in labels),
        "geometry_undecided": sum(b is None for b in truth),
        "agreement": sum(a == b for a, b in pairs) / len(pairs) if pairs else None,
        "cross_validated_accuracy": learned.report.get("cross_validated_accuracy"),
        "threshold": threshold, "per_mode": per_mode,
        "dataset_fingerprint": dataset_fingerprint(dataset), "code": code, "environment": environment_info(),
        "started": started, "wall_s": time.time() - t0,
    }


def markdown(rows: list[dict], per_mode: int, threshold: float) -> str:
    L = ["| task | annotated episodes | held out | labeled (abstained) | agreement with geometry | "
         "cross-validated accuracy on the annotated subset |", "|---|---|---|---|---|---|"]
    for r in rows:
        ann = ", ".join(f"{m} {n}" for m, n in r["annotated_per_mode"].items())
        agr = "-" if r["agreement"] is None else f"{100 * r['agreement']:.1f} %"
        cv = "-" if r["cross_validated_accuracy"] is None else f"{100 * r['cross_validated_accuracy']:.1f} %"
        L.append(f"| {r['task']} | {ann} | {r['held_out']} | {r['labeled']} ({r['abstained']}) | {agr} | {cv} |")
    L += ["", f"Learned labeler: logistic regression on the state trajectory (16 time points of the first 40 "
          f"steps), {per_mode} annotated episodes per mode, confidence threshold {threshold}. Regenerate: "
          f"`python scripts/labeler_agreement.py --per-mode {per_mode} --threshold {threshold}` (records "
          "`labeler_agreement_<task>`)."]
    return "\n".join(L)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--per-mode", type=int, default=10)
    ap.add_argument("--threshold", type=float, default=0.8)
    ap.add_argument("--tasks", default=",".join(DATASETS), help="comma-separated tasks")
    ap.add_argument("--no-record", action="store_true", help="print only; write no record")
    ap.add_argument("--overwrite-record", action="store_true", help="replace existing records")
    a = ap.parse_args(argv)
    rows = []
    for task_name in a.tasks.split(","):
        rel = DATASETS[task_name]
        path = ROOT / rel
        if not (path / "meta.json").exists():
            print(f"{task_name}: no dataset at {rel}, skipped")
            continue
        name = record_name(task_name)
        if not a.no_record:
            check_writable(name, overwrite=a.overwrite_record)
        r = agreement(task_name, path, a.per_mode, a.threshold)
        rows.append(r)
        if not a.no_record:
            print(f"record: {write_record(r, 'labeler_agreement', name, overwrite=a.overwrite_record)}")
    print(markdown(rows, a.per_mode, a.threshold))
    return 0


def record_name(task_name: str) -> str:
    return f"labeler_agreement_{task_name}"


if __name__ == "__main__":
    sys.exit(main())
