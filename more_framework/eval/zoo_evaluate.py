"""``more zoo evaluate``: closed-loop evaluation of a zoo entry on its own task, recorded beside the entry.

The entry's provenance names its task (with the options it was made with) and backbone; the policy is loaded
after verifying the entry's checksums, rolled out from held-out initial states, and the result (SR / TCR per
desired set with counts and 95 % intervals, the mode distribution, the code fingerprint taken before the
evaluation started) is added to the zoo as a new checksummed evaluation file. The entry is never modified.
"""

from __future__ import annotations

import time

from ..plugin_api.manager import default_registry
from ..progress import console
from ..zoo.provenance import code_fingerprint, environment_info
from ..zoo.store import ZooEntry, ZooError, ZooStore
from .metrics import avg_max, rollout_summary
from .rollout import rollout_policy


def evaluation_id(split: str, seeds: int, seed_start: int, sample_seed: int) -> str:
    return f"{split}-n{seeds}-from{seed_start}-sample{sample_seed}"


def check_new_evaluation(store: ZooStore, ref: str, *, split: str = "eval", seeds: int = 50,
                         seed_start: int = 100_000, sample_seed: int = 0) -> ZooEntry:
    """The entry ``ref``, verified, when it holds no evaluation with these settings yet (ZooError otherwise: an
    evaluation is never replaced). ``evaluate_entry``'s defaults are these."""
    entry = store.resolve(ref, verify=True)
    eval_id = evaluation_id(split, seeds, seed_start, sample_seed)
    if any(e["id"] == eval_id for e in store.evaluations(entry)):
        raise ZooError(f"{entry.ref} already has the evaluation {eval_id!r}; evaluations are never replaced "
                       "(change --split, --seeds, --seed-start or --sample-seed)")
    return entry


def evaluate_entry(store: ZooStore, ref: str, *, split: str = "eval", seeds: int = 50, seed_start: int = 100_000,
                   sample_seed: int = 0, targets: list[tuple[str, ...]] | None = None,
                   record_in_zoo: bool = True) -> dict:
    if record_in_zoo:
        entry = check_new_evaluation(store, ref, split=split, seeds=seeds, seed_start=seed_start,
                                     sample_seed=sample_seed)
    else:
        entry = store.resolve(ref, verify=True)
    prov = entry.provenance
    task_name, backbone_name = prov.get("task"), prov.get("backbone")
    if not task_name or not backbone_name:
        raise ZooError(f"{entry.ref}: its provenance names no task or backbone; it cannot be evaluated")
    spec = prov.get("spec") or {}
    task_opts = (spec.get("task") or {}).get("options") or {}
    backbone_opts = (spec.get("policy") or {}).get("options") or {}
    eval_id = evaluation_id(split, seeds, seed_start, sample_seed)
    reg = default_registry()
    task = reg.create("task", task_name, task_opts)
    backbone = reg.create("backbone", backbone_name, backbone_opts)
    code = code_fingerprint([task, backbone])
    started = time.strftime("%Y-%m-%dT%H:%M:%S%z")
    t0 = time.time()
    policy = backbone.load(entry.path)
    seed_list = list(range(seed_start, seed_start + seeds))
    eps = rollout_policy(task, policy, seed_list, split=split, sample_seed=sample_seed,
                         description=f"eval: {entry.ref} ({split})")
    modes = [task.geometry_mode(e) for e in eps]
    targets = targets or [(m,) for m in task.modes]
    rows = {"+".join(t): rollout_summary([e.success for e in eps], modes, t) for t in targets}
    first = next(iter(rows.values()))
    report = {
        "entry": entry.ref, "entry_digest": entry.digest, "entry_kind": prov.get("kind"), "task": task.name,
        "backbone": backbone.name, "eval": {"split": split, "seeds": seeds, "seed_start": seed_start,
                                            "sample_seed": sample_seed},
        "targets": rows, "sr": avg_max([r["sr"] for r in rows.values()]), "tcr": first["tcr"],
        "tcr_ci95": first["tcr_ci95"], "n": first["n"], "completed": first["completed"],
        "modes": first["modes"], "modes_completed": first["modes_completed"],
        "code": code, "environment": environment_info(), "started": started, "wall_s": time.time() - t0,
        "loaded": {entry.ref: entry.digest},
    }
    if record_in_zoo:
        report["zoo_evaluation"] = {"id": eval_id, "path": str(store.add_evaluation(entry, eval_id, report))}
        console.print(f"recorded the evaluation {eval_id} of {entry.ref}")
    return report
