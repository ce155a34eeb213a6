"""The markdown page of a benchmark result, rendered from its JSON record (benchmarks/results/NAME.json).

`benchmarks/bench_edit.py` writes the JSON and calls this; `scripts/results_table.py` re-renders every page, so
a page never holds a number its record does not.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(Path(__file__).resolve().parent))

from record_tables import code_cell  # noqa: E402

RESULTS = ROOT / "benchmarks" / "results"


def _ratio_sentence(lat: dict, spread: dict | None) -> str:
    """Whether the measured ratio is within the measured spread of per-round ratios around 1."""
    if not spread:
        return ""
    lo, hi = spread["p05"], spread["p95"]
    inside = lo <= 1.0 <= hi
    return (f" The per-round ratios spread from {lo:.3f} to {hi:.3f} (5th-95th percentile); 1 lies "
            + ("inside that spread, so the measured ratio differs from 1 by no more than the timing noise."
               if inside else "outside it: the difference is larger than the timing noise of this run."))


def _gib(n) -> str:
    return "-" if n is None else f"{n / 2 ** 30:.2f} GiB"


def render_pi05_gpu(out: dict, name: str) -> str:
    """The page of a `benchmarks/bench_pi05_gpu.py` record: edit steps per second and peak memory of π0.5 at full
    width under a runtime (device, dtype, gradient checkpointing, trainable parts, LoRA), beside the estimate."""
    m, code, rt, mod, est = out["machine"], out.get("code") or {}, out["runtime"], out["model"], out["estimate"]
    notes: list[str] = []
    commit = code_cell(out, notes, name) if code else "not recorded"
    lora = f"LoRA rank {rt['lora']['rank']}" if rt.get("lora") else "no LoRA"
    trainable = rt["trainable"] if isinstance(rt["trainable"], str) else ", ".join(rt["trainable"])
    peak = out.get("peak_memory_bytes")
    tiny = " A tiny model (the script checked on the CPU), not π0.5 at full width." if out.get("tiny") else ""
    ckpt = "on" if rt["gradient_checkpointing"] else "off"
    md = [
        f"# Benchmark `{name}`: MoRE edit steps of π0.5 at full width, reduced depth", "",
        f"Machine: {m['device']} ({m['device_type']}), torch {m['torch']}"
        + (f", CUDA {m['cuda']}" if m.get("cuda") else "") + f". Command: `{out['command']}` ({out['date']}; code "
        f"{commit}).{tiny}", "",
        f"Model: {mod['depth']} Gemma layers per stack (π0.5: 18), {mod['vision_depth']} SigLIP layers (27), widths "
        f"{mod['width']} / {mod['expert_width']}, vocabulary {mod['vocab_size']:,}, {mod['cameras']} cameras at "
        f"{mod['image_size']} px ({mod['prefix_tokens']} prefix tokens), chunks of {mod['chunk_size']}; "
        f"{out['parameters'] / 1e6:,.1f} M parameters, {out['trained_parameters'] / 1e6:,.2f} M trained. "
        f"Runtime: {rt['device']}, {rt['dtype']}, gradient checkpointing {ckpt}, "
        f"trainable {trainable}, {lora}. Synthetic observations; weights from the model's initialisation.", "",
        "| quantity | value |", "|---|---|",
        f"| edit steps (retain + redirect, batch {out['batch_size_per_term']} each), after one warm-up step | "
        f"{out['steps']} |",
        f"| **steps per second** | **{out['steps_per_s']:.3f}** ({1e3 * out['s_per_step']:.0f} ms/step) |",
        f"| peak memory allocated on the device | {_gib(peak)} |",
        f"| memory after setup (base, runtime copy, edited copy) | {_gib(out.get('memory_after_setup_bytes'))} |",
        f"| estimate (`more inspect`'s formula: weights + gradients + AdamW + activations) | {_gib(est['total'])} "
        f"(weights {_gib(est['weights'])}, gradients {_gib(est['gradients'])}, AdamW {_gib(est['optimizer'])}, "
        f"activations ~{_gib(est['activations'])}) |",
        f"| peak resident memory of the process (host) | {_gib(out.get('peak_rss_bytes'))} |", "",
        "The estimate counts the weights the edit trains; the measurement also holds the base policy in float32 and "
        "the runtime copy the edited one is made from, as an edit run does. "
        + ("After the steps the edited policy, finalized, has the base's network (the same state-dict keys, shapes "
           "and dtypes)." if out.get("same_network") else "The finalized edited policy is **not** the base's "
                                                          "network."), "",
    ]
    if notes:
        md += notes + [""]
    return "\n".join(md)


def _goal(ratio: float, goal: float = 1.3) -> str:
    return f"**{ratio:.2f}** ({'within' if ratio <= goal else 'above'} the goal of {goal})"


def render_overhead(out: dict, name: str) -> str:
    """The page of a `benchmarks/bench_overhead.py` record: edit step alone vs whole edit, simulator + policy
    alone vs evaluation, and the scaling rows (the plots are in NAME.png)."""
    m, e, ev, sc = out["machine"], out["edit"], out["eval"], out["scaling"]
    notes: list[str] = []
    commit = code_cell(out, notes, name) if out.get("code") else "not recorded"
    st = e["step_alone"]
    steps = e["steps_run"] or e["steps"]
    quick = " A `--quick` run (a check of the script, not a result)." if out.get("quick") else ""
    md = [
        f"# Benchmark `{name}`: where the time of a MoRE edit of `{out['spec']}` toward `{out['target']}` goes", "",
        f"Machine: {m['cpu']}, {m['cpus']} cores, {m['torch_threads']} torch threads, torch {m['torch']} (1-minute "
        f"load average {m['load_average_1min_at_start']:.1f} at the start, {m['load_average_1min_at_end']:.1f} at "
        f"the end: wall times include any concurrent work). Base policy `{out['base']}` "
        f"({out['parameters'] / 1e6:.2f} M parameters). Command: `{out['command']}` ({out['date']}; code "
        f"{commit}).{quick}", "",
        "| quantity | value |", "|---|---|",
        f"| edit step alone (retain + redirect, batch {e['batch_size']} per term; median of {st['repeats']}) | "
        f"{1e3 * st['median_s']:.0f} ms |",
        *([f"| edit step alone at {k} torch thread{'s' if k != '1' else ''} | {1e3 * v:.0f} ms |"
           for k, v in st.get("median_s_by_threads", {}).items()]),
        f"| whole edit: {steps} of {e['steps']} steps, held-out check every {e['val_every']} | "
        f"{e['edit_wall_s']:.1f} s |",
        f"| engine overhead: whole edit / (steps x step alone) | {_goal(e['overhead_ratio'])} |",
        f"| classifier fit (feature caching + training) | {e['classifier_fit_s']:.1f} s |",
        f"| evaluation: {ev['rollouts']} closed-loop rollouts ({ev['env_steps']} env steps), in-process | "
        f"{ev['wall_s']:.1f} s |",
        f"| simulator alone (recorded actions, lock-step) / policy alone ({ev['policy_calls']} batched calls) | "
        f"{ev['simulator_s']:.1f} s / {ev['policy_s']:.1f} s |",
        f"| evaluation overhead: evaluation / (simulator + policy) | {_goal(ev['overhead_ratio'])} |", "",
        f"![scaling]({name}.png)", "",
        "Whole-edit time vs editing-data size (the spec's per-mode counts scaled; "
        f"{sc['edit_vs_data'][0]['steps_run'] if sc['edit_vs_data'] else '-'} edit steps each):", "",
        "| per-mode episodes | train / held-out windows | classifier fit s | edit wall s |", "|---|---|---|---|",
    ]
    for row in sc["edit_vs_data"]:
        pm = ", ".join(f"{k} {v}" for k, v in row["per_mode"].items())
        md.append(f"| {pm} | {row['train_windows']} / {row['val_windows']} | {row['classifier_fit_s']:.1f} | "
                  f"{row['edit_wall_s']:.1f} |")
    md += ["", "Edit-step time vs model size (the backbone's layers narrower or wider, fresh weights):", "",
           "| layer widths | parameters | edit step ms |", "|---|---|---|"]
    for row in sc["step_vs_model"]:
        md.append(f"| {row['down_dims']} | {row['parameters'] / 1e6:.2f} M | {1e3 * row['median_s']:.0f} |")
    md += ["", "Evaluation time vs rollouts and simulator worker processes (0: in-process):", "",
           "| rollouts | workers | env steps | wall s |", "|---|---|---|---|"]
    for row in sc["eval_vs_rollouts"]:
        md.append(f"| {row['rollouts']} | {row['workers']} | {row['env_steps']} | {row['wall_s']:.1f} |")
    md.append("")
    if notes:
        md += notes + [""]
    return "\n".join(md)


def render_distributed_eval(out: dict, name: str) -> str:
    """The page of a `benchmarks/bench_distributed_eval.py` record: evaluation wall time against Ray actors beside
    the local batched evaluation, the protocol's cost per step, the agreement of the episodes, and the projection
    to more single-core actors. Every sentence is computed from the record's numbers."""
    m, code, loc, runs = out["machine"], out.get("code") or {}, out["local"], out["distributed"]
    notes: list[str] = []
    commit = code_cell(out, notes, name) if code else "not recorded"
    n = out["rollouts"]
    md = [
        f"# Benchmark `{name}`: distributed evaluation of `{out['base']}` on Ray actors", "",
        f"Machine: {m['cpu']}, {m['cpus']} CPUs, torch {m['torch']}, Ray {m['ray']} (1-minute load average "
        f"{m['load_average_1min_at_end']:.1f} at the end: wall times include any concurrent work). A local Ray "
        f"cluster of {out['ray_cluster_cpus']} CPUs on loopback (started in {out['ray_init_s']:.1f} s). {n} Push-T "
        f"rollouts ({out['env_steps']} env steps, {loc['policy_steps']} lock-step policy calls, "
        f"{out['n_action_steps']} actions each). Command: `{out['command']}` ({out['date']}; code {commit}).", "",
        f"| evaluation | wall time (warm) | speed-up vs local ({m['torch_threads_local']} threads / 1 thread) | first "
        "run (actors started) | slowest actor's compute per step | protocol cost per step | same outcome / mode / "
        "length | max abs action difference |",
        "|---|---|---|---|---|---|---|---|",
        f"| local, batched, {m['torch_threads_local']} torch threads | {loc['wall_s']:.2f} s | 1.00 / "
        f"{loc['wall_s_1_thread'] / loc['wall_s']:.2f} | - | - | - | - | - |",
        f"| local, batched, 1 torch thread | {loc['wall_s_1_thread']:.2f} s | {loc['wall_s'] / loc['wall_s_1_thread']:.2f} "
        "/ 1.00 | - | - | - | - | - |",
    ]
    for r in runs:
        ag = r["agreement"]
        md.append(f"| {r['actors']} actor{'s' if r['actors'] > 1 else ''} ({r['cpus_per_actor']:g} CPU each) | "
                  f"{r['wall_s']:.2f} s | {r['speedup_vs_local']:.2f} / {loc['wall_s_1_thread'] / r['wall_s']:.2f} | "
                  f"{r['cold_wall_s']:.1f} s | "
                  f"{1e3 * r['critical_s_per_step']:.0f} ms | {1e3 * r['protocol_s_per_step']:.1f} ms | "
                  f"{ag['same_success']} / {ag['same_mode']} / {ag['same_length']} of {ag['n']} | "
                  f"{ag['max_abs_action_diff']:.1e} |")
    best = max(runs, key=lambda r: r["speedup_vs_local"])
    one = next((r for r in runs if r["actors"] == 1), runs[0])
    t_pol = {int(k): v for k, v in out["policy_s_by_batch_1_thread"].items()}
    big, small = max(t_pol), min(t_pol)
    proj = {int(k): v for k, v in out["projection"]["wall_s_by_actors"].items()}
    p1 = proj[min(proj)]
    best_proj = min(proj, key=proj.get)
    same_all = all(r["agreement"]["same_reset"] == n and r["agreement"]["same_success"] == n
                   and r["agreement"]["same_mode"] == n for r in runs)
    worst = max(r["agreement"]["max_abs_action_diff"] for r in runs)
    overhead = out["projection"]["protocol_s_per_step"]
    md += [
        "",
        f"Wall times are the median of {len(loc['wall_s_runs'])} warm runs. On these {m['cpus']} CPUs the fastest "
        f"distributed configuration, {best['actors']} actor{'s' if best['actors'] > 1 else ''}, ran "
        f"{best['speedup_vs_local']:.2f} times as fast as the local evaluation"
        + f" with {m['torch_threads_local']} torch threads and {loc['wall_s_1_thread'] / best['wall_s']:.2f} times as "
        f"fast as the local evaluation with one."
        + (f" More actors were slower than one: the slowest actor's compute per step rose from "
           f"{1e3 * one['critical_s_per_step']:.0f} ms (one actor, the whole batch) to "
           + ", ".join(f"{1e3 * r['critical_s_per_step']:.0f} ms ({r['actors']} actors)" for r in runs if r is not one)
           + f", although each share is smaller: the actors share these {m['cpus']} CPUs with the driver and any "
           "other work." if best is one and len(runs) > 1 else "")
        + f" With one actor the slowest actor's compute is {1e3 * one['critical_s_per_step']:.0f} ms per policy "
        f"step and the lock-step protocol (Ray calls, gathering the results) adds "
        f"{1e3 * one['protocol_s_per_step']:.1f} ms, {100 * one['protocol_s_per_step'] / one['critical_s_per_step']:.0f}"
        " % of it.",
        "",
        (f"Episodes: in every configuration all {n} resets, outcomes and modes were the local evaluation's"
         if same_all else "Episodes: **not** every reset, outcome or mode was the local evaluation's (see the table)")
        + f"; actions differed by at most {worst:.1e} (float effects of computing the batch in parts; the sampling "
        "noise is the local evaluation's).",
        "",
        "| batch size | policy call, one thread |", "|---|---|",
        *(f"| {b} | {1e3 * t:.0f} ms |" for b, t in sorted(t_pol.items())),
        "",
        f"A policy call on one thread takes {1e3 * t_pol[big]:.0f} ms for a batch of {big} and {1e3 * t_pol[small]:.0f}"
        f" ms for {small}: splitting the batch over N actors cuts each actor's call by at most "
        f"{t_pol[big] / t_pol[small]:.1f} times. Projected from these measurements (per step the slowest share's "
        f"policy call and simulator steps at {1e6 * out['projection']['env_s_per_env_step']:.0f} µs per env step, "
        f"plus the median protocol cost of {1e3 * overhead:.1f} ms; the active counts of the local run), N "
        "single-core actors with a core each would take:",
        "",
        "| actors | projected time of the policy steps | vs 1 actor |", "|---|---|---|",
        *(f"| {k} | {v:.2f} s | {p1 / v:.2f} |" for k, v in sorted(proj.items())),
        "",
        (f"The projection is fastest at {best_proj} actors ({p1 / proj[best_proj]:.2f} times one actor): beyond "
         "that the per-call time no longer falls with the share while the protocol cost per step stays."
         if best_proj < max(proj) else f"The projection still falls at {best_proj} actors, one environment each "
         f"({p1 / proj[best_proj]:.2f} times one actor), where the per-call floor (batch 1) and the protocol cost "
         "remain.")
        + " It assumes the protocol cost measured here on loopback; across machines each step also pays the "
        "network round trip.",
        "",
    ]
    if notes:
        md += notes + [""]
    return "\n".join(md)


def plot_overhead(out: dict, path: Path) -> Path:
    """Three small panels from an overhead record: edit time vs data, step time vs parameters, eval time vs
    rollouts per worker count."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    sc = out["scaling"]
    fig, ax = plt.subplots(1, 3, figsize=(11, 3.2))
    d = sc["edit_vs_data"]
    ax[0].plot([r["train_windows"] for r in d], [r["edit_wall_s"] for r in d], "o-", label="edit")
    ax[0].plot([r["train_windows"] for r in d], [r["classifier_fit_s"] for r in d], "s--", label="classifier fit")
    ax[0].set(xlabel="train windows", ylabel="s", title="edit vs editing data")
    ax[0].legend(fontsize=8)
    mrow = sc["step_vs_model"]
    ax[1].plot([r["parameters"] / 1e6 for r in mrow], [1e3 * r["median_s"] for r in mrow], "o-")
    ax[1].set(xlabel="parameters (M)", ylabel="ms / edit step", title="edit step vs model size")
    for w in sorted({r["workers"] for r in sc["eval_vs_rollouts"]}):
        rows = [r for r in sc["eval_vs_rollouts"] if r["workers"] == w]
        ax[2].plot([r["rollouts"] for r in rows], [r["wall_s"] for r in rows], "o-", label=f"{w} workers")
    ax[2].set(xlabel="rollouts", ylabel="s", title="evaluation vs rollouts")
    ax[2].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


def render_frozen_inputs(out: dict, name: str) -> str:
    """The page of a `benchmarks/bench_frozen_inputs.py` record: an image-DP edit step with the frozen encoder's
    features cached in the windows against the same step recomputing them."""
    m = out["machine"]
    notes: list[str] = []
    commit = code_cell(out, notes, name) if out.get("code") else "not recorded"
    plain, cached = out["median_step_s_recomputed"], out["median_step_s_cached"]
    quick = " A `--quick` run (a check of the script, not a result)." if out.get("quick") else ""
    agree = abs(out["first_loss_cached"] - out["first_loss_recomputed"]) <= 1e-4 * abs(out["first_loss_recomputed"])
    per_window = out["cache_s"] / (2 * out["windows_per_term"])
    breakeven = out["cache_s"] / (plain - cached) if plain > cached else None
    md = [
        f"# Benchmark `{name}`: an image Diffusion Policy's edit step with its frozen encoder's features cached", "",
        f"Machine: {m['cpu']}, {m['cpus']} cores, {m['torch_threads']} torch threads, torch {m['torch']} (1-minute "
        f"load average {m['load_average_1min_at_start']:.1f} at the start, {m['load_average_1min_at_end']:.1f} at "
        f"the end: wall times include any concurrent work). Architecture of `{out['config_from']}` "
        f"({out['parameters'] / 1e6:.2f} M parameters, {out['encoder_parameters'] / 1e6:.2f} M of them in the "
        f"encoder), fresh weights, synthetic windows of {out['frames_per_window']} frames. Command: "
        f"`{out['command']}` ({out['date']}; code {commit}).{quick}", "",
        "| quantity | value |", "|---|---|",
        f"| edit step, encoder recomputed (retain + redirect + anchor, batch {out['batch_size_per_term']} per term; "
        f"median of {len(out['step_s_recomputed'])}, before and after the cached steps) | {plain:.2f} s |",
        f"| edit step, features read from the windows (median of {len(out['step_s_cached'])}) | {cached:.2f} s |",
        f"| **speed-up of a step** | **x{plain / cached:.1f}** |",
        f"| computing the features once, {2 * out['windows_per_term']} windows | {out['cache_s']:.1f} s "
        f"({1e3 * per_window:.1f} ms per window) |",
        "| the cache has paid for itself after | "
        + (f"{breakeven:.1f} steps |" if breakeven is not None else "never (no step is faster) |"),
        f"| first step's loss, recomputed / cached | {out['first_loss_recomputed']:.6f} / "
        f"{out['first_loss_cached']:.6f} ({'the same to 1e-4' if agree else 'they differ'}) |",
    ]
    return "\n".join(md + ([""] + notes if notes else [])) + "\n"


def render(out: dict, name: str) -> str:
    if out.get("benchmark") == "frozen_inputs":
        return render_frozen_inputs(out, name)
    if out.get("benchmark") == "pi05_gpu_edit":
        return render_pi05_gpu(out, name)
    if out.get("benchmark") == "overhead":
        return render_overhead(out, name)
    if out.get("benchmark") == "distributed_eval":
        return render_distributed_eval(out, name)
    m, code = out["machine"], out.get("code") or {}
    notes: list[str] = []
    commit = code_cell(out, notes, name) if code else "not recorded"
    arch = out.get("architecture") or {}
    same = arch.get("same_network")
    flops = out["flops_per_chunk_batch1"]
    lat1 = out["latency_batch1"]
    md = [
        f"# Benchmark `{name}`: MoRE edit of `{out['spec']}` toward `{out['target']}`", "",
        f"Machine: {m['cpu']}, {m['torch_threads']} torch threads, torch {m['torch']} (1-minute load average "
        f"{m['load_average_1min_at_end']:.1f} at the end: wall times include any concurrent work; the latency ratio "
        f"interleaves the two policies). Base policy `{out['base']}` ({out['parameters'] / 1e6:.2f} M parameters). "
        f"Command: `python benchmarks/bench_edit.py {out['spec']} {out['target']} {name}` ({out['date']}; code "
        f"{commit}).", "",
        "| quantity | value |", "|---|---|",
        f"| classifier fit (feature caching + training) | {out['classifier_fit_s']:.1f} s |",
        f"| MoRE edit, {out['edit']['steps']} steps, batch {out['edit']['batch_size']} per term | "
        f"{out['edit']['wall_s']:.1f} s ({1e3 * out['edit']['s_per_step']:.0f} ms/step) |",
        f"| evaluation, {out['eval']['rollouts']} closed-loop rollouts ({out['eval']['env_steps']} env steps), batched "
        f"| {out['eval']['wall_s']:.1f} s |",
        f"| FLOPs per action chunk, batch 1: base / edited (exact count) | {flops['base'] / 1e6:.2f} M / "
        f"{flops['edited'] / 1e6:.2f} M (ratio {flops['edited'] / flops['base']:.3f}) |",
        f"| latency, batch 1: base / edited | {lat1['base_ms']:.2f} ms / {lat1['edited_ms']:.2f} ms |",
        f"| **latency ratio edited / base, batch 1** (median of per-round ratios) | **{lat1['ratio']:.3f}** |",
        f"| latency ratio edited / base, batch 1, CPU time of the call | {lat1['cpu_ratio']:.3f} |",
        f"| latency ratio edited / base, batch 50 (wall / CPU time) | {out['latency_batch50']['ratio']:.3f} / "
        f"{out['latency_batch50']['cpu_ratio']:.3f} |", "",
    ]
    if arch:
        md.append(("The edited checkpoint is the base policy's network with other weights: the same state-dict keys, "
                   "shapes, dtypes and FLOPs per action chunk." if same else
                   "The edited checkpoint is **not** the base policy's network: " + ", ".join(
                       k for k, v in arch.items() if k != "same_network" and not v) + " differ.")
                  + _ratio_sentence(lat1, out.get("latency_batch1_spread")))
    else:
        md.append("This record has no architecture comparison; it makes no claim about the edited network.")
    md.append("")
    if notes:
        md += notes + [""]
    return "\n".join(md)


def rendered() -> dict[Path, str]:
    out = {}
    for j in sorted(RESULTS.glob("*.json")):
        out[j.with_suffix(".md")] = render(json.loads(j.read_text()), j.stem)
    return out
