"""Speed benchmark of a MoRE edit: edit wall time, closed-loop evaluation time, and the inference latency of the
edited policy relative to the base policy (interleaved calls in one process; must be 1.00 within noise).

    python benchmarks/bench_edit.py specs/push_t.yaml left push_t
    python benchmarks/bench_edit.py specs/knife_handover.yaml handle_first knife_handover

writes benchmarks/results/<name>.json (refused if it exists, unless --overwrite; the record: numbers, machine, the code fingerprint taken at the start) and
<name>.md rendered from it (scripts/bench_render.py). Uses the spec's base policy and settings for one target.
"""

from __future__ import annotations

import json
import os
import platform
import sys
import time
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "scripts"))

from bench_render import render  # noqa: E402
from machine import cpu_name  # noqa: E402

from more_framework.atomic import write_text_atomic  # noqa: E402
from more_framework.engine import compare_architecture, load_editing_data, loaded_checkpoints  # noqa: E402
from more_framework.eval.latency import compare_latency, count_flops, latency_ratio, ratio_spread  # noqa: E402
from more_framework.eval.rollout import rollout_policy  # noqa: E402
from more_framework.plugin_api.interfaces import MethodContext  # noqa: E402
from more_framework.records import modules_used  # noqa: E402
from more_framework.resolve import resolve_spec  # noqa: E402
from more_framework.spec.loader import load_spec  # noqa: E402
from more_framework.zoo.provenance import code_fingerprint  # noqa: E402


def main(argv: list[str]) -> int:
    overwrite = "--overwrite" in argv
    argv = [a for a in argv if a != "--overwrite"]
    if len(argv) != 3:
        print(__doc__)
        return 2
    spec_path, target, name = argv
    result = ROOT / "benchmarks" / "results" / f"{name}.json"
    if result.exists() and not overwrite:  # refused before any work
        print(f"{result} exists; pass --overwrite to replace it")
        return 2
    os.environ.setdefault("MORE_PROGRESS", "0")
    spec = load_spec(ROOT / spec_path, [f"targets=[[{target}]]", "method.name=more"])
    r = resolve_spec(spec)
    code = code_fingerprint([r.task, r.backbone, r.extractor, r.labeler, r.method])  # before any work
    started = time.strftime("%Y-%m-%dT%H:%M:%S%z")
    base = r.load_base()
    data = load_editing_data(r, spec, base)  # the engine's own steps, timed one by one
    ctx = MethodContext(r, base, data, {})

    t0 = time.perf_counter()
    r.method.prepare(ctx, 0)  # MoRE: feature caching + the mode classifier
    t_clf = time.perf_counter() - t0
    t0 = time.perf_counter()
    res = r.method.apply(ctx, (target,), 0)  # the gated edit
    t_edit = time.perf_counter() - t0

    seeds = list(range(spec.eval.seed_start, spec.eval.seed_start + spec.eval.seeds))
    t0 = time.perf_counter()
    eps = rollout_policy(r.task, base, seeds, sample_seed=0)
    t_eval = time.perf_counter() - t0
    steps = sum(len(e) for e in eps)

    b1 = data.val.batch(torch.arange(1))["obs"]
    b50 = data.val.batch(torch.arange(50))["obs"]
    lat1 = compare_latency({"base": base, "edited": res.policy}, b1, repeats=200)
    lat50 = compare_latency({"base": base, "edited": res.policy}, b50, repeats=40)
    flops = {"base": count_flops(base, b1), "edited": count_flops(res.policy, b1)}
    out = {
        "flops_per_chunk_batch1": flops,
        "machine": {"cpu": cpu_name(), "torch_threads": torch.get_num_threads(), "torch": torch.__version__,
                    "python": platform.python_version(),
                    "load_average_1min_at_end": os.getloadavg()[0]},
        "base": r.base_entry.ref if r.base_entry else str(r.base_path),
        "classifier_fit_s": t_clf,
        "edit": {"steps": spec.edit.steps, "batch_size": spec.edit.batch_size, "wall_s": t_edit,
                 "s_per_step": t_edit / spec.edit.steps},
        "eval": {"rollouts": len(eps), "env_steps": steps, "wall_s": t_eval},
        "latency_batch1": {"base_ms": 1e3 * lat1["base"]["median_s"], "edited_ms": 1e3 * lat1["edited"]["median_s"],
                           "ratio": latency_ratio(lat1), "cpu_ratio": latency_ratio(lat1, clock="cpu"), "repeats": 200},
        "latency_batch50": {"base_ms": 1e3 * lat50["base"]["median_s"],
                            "edited_ms": 1e3 * lat50["edited"]["median_s"],
                            "ratio": latency_ratio(lat50), "cpu_ratio": latency_ratio(lat50, clock="cpu"),
                            "repeats": 40},
        "parameters": int(sum(p.numel() for p in base.parameters())),
        "architecture": compare_architecture(base, res.policy, flops),
        "latency_batch1_spread": ratio_spread(lat1),
        "date": time.strftime("%Y-%m-%d"),
        "code": code, "started": started, "loaded": loaded_checkpoints(r), "modules_used": modules_used(),
    }
    res_dir = ROOT / "benchmarks" / "results"
    res_dir.mkdir(parents=True, exist_ok=True)
    out.update(spec=spec_path, target=target)
    write_text_atomic(result, json.dumps(out, indent=1) + "\n", replace=overwrite)
    md = render(out, name)
    write_text_atomic(res_dir / f"{name}.md", md, replace=True)
    print(md)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
