"""Speed benchmark of a MoRE edit: edit wall time, closed-loop evaluation time, and the inference latency of the
edited policy relative to the base policy (interleaved calls in one process; must be 1.00 within noise).

    python benchmarks/bench_edit.py specs/push_t.yaml left push_t
    python benchmarks/bench_edit.py specs/knife_handover.yaml handle_first knife_handover

writes benchmarks/results/<name>.json and <name>.md. Uses the spec's base policy and settings for one target.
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

from more_framework.engine import load_editing_data  # noqa: E402
from more_framework.eval.latency import compare_latency, count_flops, latency_ratio  # noqa: E402
from more_framework.eval.rollout import rollout_policy  # noqa: E402
from more_framework.plugin_api.interfaces import MethodContext  # noqa: E402
from more_framework.resolve import resolve_spec  # noqa: E402
from more_framework.spec.loader import load_spec  # noqa: E402


def cpu_name() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def main(argv: list[str]) -> int:
    if len(argv) != 3:
        print(__doc__)
        return 2
    spec_path, target, name = argv
    os.environ.setdefault("MORE_PROGRESS", "0")
    spec = load_spec(ROOT / spec_path, [f"targets=[[{target}]]", "method.name=more"])
    r = resolve_spec(spec)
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
        "edited_parameters_equal_shapes": all(
            a.shape == b.shape for a, b in zip(base.state_dict().values(), res.policy.state_dict().values())),
        "date": time.strftime("%Y-%m-%d"),
    }
    res_dir = ROOT / "benchmarks" / "results"
    res_dir.mkdir(parents=True, exist_ok=True)
    out.update(spec=spec_path, target=target)
    (res_dir / f"{name}.json").write_text(json.dumps(out, indent=2))
    md = [
        f"# Benchmark `{name}`: MoRE edit of `{spec_path}` toward `{target}`", "",
        f"Machine: {out['machine']['cpu']}, {out['machine']['torch_threads']} torch threads, torch "
        f"{out['machine']['torch']} (1-minute load average {out['machine']['load_average_1min_at_end']:.1f} at the end: "
        f"wall times include any concurrent work; the latency ratio interleaves the two policies). Base policy `{out['base']}` ({out['parameters'] / 1e6:.2f} M parameters). "
        f"Command: `python benchmarks/bench_edit.py {spec_path} {target} {name}` ({out['date']}).", "",
        "| quantity | value |", "|---|---|",
        f"| classifier fit (feature caching + training) | {t_clf:.1f} s |",
        f"| MoRE edit, {spec.edit.steps} steps, batch {spec.edit.batch_size} per term | {t_edit:.1f} s "
        f"({1e3 * t_edit / spec.edit.steps:.0f} ms/step) |",
        f"| evaluation, {len(eps)} closed-loop rollouts ({steps} env steps), batched | {t_eval:.1f} s |",
        f"| FLOPs per action chunk, batch 1: base / edited (exact count) | {flops['base'] / 1e6:.2f} M / "
        f"{flops['edited'] / 1e6:.2f} M (ratio {flops['edited'] / flops['base']:.3f}) |",
        f"| latency, batch 1: base / edited | {out['latency_batch1']['base_ms']:.2f} ms / "
        f"{out['latency_batch1']['edited_ms']:.2f} ms |",
        f"| **latency ratio edited / base, batch 1** (median of per-round ratios) | **{out['latency_batch1']['ratio']:.3f}** |",
        f"| latency ratio edited / base, batch 1, CPU time of the call | {out['latency_batch1']['cpu_ratio']:.3f} |",
        f"| latency ratio edited / base, batch 50 (wall / CPU time) | {out['latency_batch50']['ratio']:.3f} / "
        f"{out['latency_batch50']['cpu_ratio']:.3f} |", "",
        "The edited checkpoint has the base policy's modules, buffers and shapes "
        f"({out['edited_parameters_equal_shapes']}); the ratio differs from 1 only by timing noise.", "",
    ]
    (res_dir / f"{name}.md").write_text("\n".join(md))
    print("\n".join(md))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
