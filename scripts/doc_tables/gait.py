"""docs/tasks/quadruped.md: the shipped gait's training and command tracking, from its zoo provenance."""

from __future__ import annotations

import json
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent.parent


def gait_block() -> str:
    """The quadruped task's gait entries: training (env steps, wall time, chunks and the code each ran), the learning
    curve and the command tracking measured by ``gait/publish.py``, all from the entries' provenance."""
    from more_framework.zoo.store import ZooStore

    store = ZooStore(ROOT / "zoo")
    entries = [e for e in store.list() if e.provenance.get("kind") == "gait"]
    out = [] if entries else ["No gait entry yet (`python -m more_plugins.quadruped.gait.publish`, above).", ""]
    out += _gait_training_lines()
    for e in entries:
        p = e.provenance
        tr = p["training"]
        chunks = _chunk_codes(tr["chunks"])
        out += [f"**`{e.ref}`**: {tr['env_steps'] / 1e6:.1f} M environment steps in {tr['wall_s'] / 3600:.2f} h of "
                f"training on {p['environment'].get('cpus', '?')} CPU cores ({len(tr['chunks'])} chunk(s); code at each "
                f"chunk's start: {chunks}); published by code {(p['code'].get('git_commit') or '?')[:7]}"
                f"{' (dirty tree)' if p['code'].get('git_dirty') else ''}.", "",
                *_tracking_rows(p["metrics"]["tracking"])]
        out += _curve_lines(tr["curve"])
    return "\n".join(out).rstrip()


GAIT_TRAINING = ROOT / "results" / "training" / "go1_gait"


def _chunk_codes(chunks: list[dict]) -> str:
    """``1: abc1234, 2: def5678 (dirty tree)``: the code each training chunk started on."""
    return ", ".join(f"{c['chunk']}: {(c['code'].get('git_commit') or '?')[:7]}"
                     f"{' (dirty tree)' if c['code'].get('git_dirty') else ''}" for c in chunks)


def _tracking_rows(tracking: dict) -> list[str]:
    lines = ["| command set | commands | falls | planar velocity error (m/s): mean / median / p90 | standing still "
             "| yaw-rate error (rad/s): mean / median / p90 | standing still |", "|---|---|---|---|---|---|---|"]
    for name, sm in tracking.items():
        v, w, still = sm["v_err"], sm["yaw_rate_err"], sm["standing_still"]
        lines.append(f"| {name} | {sm['n']} | {sm['falls']} | {v['mean']:.3f} / {v['median']:.3f} / {v['p90']:.3f} "
                     f"| {still['v_err']:.3f} | {w['mean']:.3f} / {w['median']:.3f} / {w['p90']:.3f} "
                     f"| {still['yaw_rate_err']:.3f} |")
    return lines


def _gait_training_lines() -> list[str]:
    """The committed training state of the gait (results/training/go1_gait): where it is, and the tracking reports
    made on exports of it."""
    if not (GAIT_TRAINING / "params.json").is_file():
        return []
    params = json.loads((GAIT_TRAINING / "params.json").read_text())
    chunks = [json.loads(x) for x in (GAIT_TRAINING / "chunks.jsonl").read_text().splitlines() if x.strip()]
    curve = [json.loads(x) for x in (GAIT_TRAINING / "curve.jsonl").read_text().splitlines() if x.strip()]
    code = _chunk_codes(chunks)
    out = [f"**Training state** (`results/training/go1_gait/`): {params['env_steps'] / 1e6:.1f} M environment steps "
           f"in {params['wall_s'] / 3600:.2f} h, {params['chunks']} chunk(s) (code at each chunk's start: {code})."]
    for f in sorted(GAIT_TRAINING.glob("tracking_*.json")):
        rep = json.loads(f.read_text())
        c = rep["code"]
        out += ["", f"Tracking of an export at {rep['trained']['env_steps'] / 1e6:.1f} M steps (`{f.name}`, code "
                f"{(c.get('git_commit') or '?')[:7]}{' (dirty tree)' if c.get('git_dirty') else ''}):", "",
                *_tracking_rows({k: v["summary"] for k, v in rep["tracking"]["sets"].items()})]
    return out + _curve_lines(curve) + [""]


def _curve_lines(rows: list[dict]) -> list[str]:
    """Brax's evaluations of a gait run, one row each."""
    out = ["", "Learning curve (Brax's evaluation episodes, 1000 steps at most, with Playground's observation noise; "
           "the tracking columns are the per-step mean of Playground's tracking rewards, exp(-error^2 / 0.25) scaled "
           "by 1.0 for the planar velocity and 0.5 for the yaw rate, so at most 1.0 and 0.5):", "",
           "| env steps (M) | hours | episode reward | episode length | linear tracking / step | yaw tracking / step "
           "| env steps/s |", "|---|---|---|---|---|---|---|"]
    for r in (r for r in rows if "eval/episode_reward" in r):
        n = max(r.get("eval/avg_episode_length", 1.0), 1.0)
        sps = f"{r['training/sps']:.0f}" if "training/sps" in r else "-"
        out.append(f"| {r['env_steps'] / 1e6:.1f} | {r['wall_s'] / 3600:.2f} | {r['eval/episode_reward']:.2f} "
                   f"| {n:.0f} | {r.get('eval/episode_reward/tracking_lin_vel', 0.0) / n:.3f} "
                   f"| {r.get('eval/episode_reward/tracking_ang_vel', 0.0) / n:.3f} | {sps} |")
    return out
