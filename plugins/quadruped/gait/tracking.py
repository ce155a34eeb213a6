"""How well the gait tracks commands: velocity and yaw-rate errors on held-out commands, in plain MuJoCo.

Each command is held from Playground's standing pose on a flat floor: ``WARMUP_S`` to get going, then the errors are
averaged over ``MEASURE_S``: the body-frame planar velocity error ``|v_xy - c_xy|`` (m/s, the IMU-frame velocity the
gait itself observes) and the yaw-rate error ``|w_z - c_yaw|`` (rad/s). A fall (trunk below 0.15 m or tipped past
60 degrees) counts as a failed command. The command sets are drawn from their own seeded stream, never used to train:

* ``uniform``: uniform over the gait's whole training range ``[-a, a]``;
* ``task``: the quadruped task's range (forward 0.3-0.9 m/s, sideways up to 0.45 m/s, yaw rate up to 0.6 rad/s),
  where the expert's commands lie.
"""

from __future__ import annotations

import numpy as np

from ..env import MIN_UP_Z, TRUNK_MIN_Z
from .controller import Gait, GaitController

WARMUP_S = 1.0
MEASURE_S = 2.0
TASK_RANGE = {"low": (0.3, -0.45, -0.6), "high": (0.9, 0.45, 0.6)}
SETS = ("uniform", "task")


def held_out_commands(gait: Gait, kind: str, n: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng([7_000 + SETS.index(kind), seed])
    if kind == "uniform":
        a = np.asarray(gait.config.command_a, float)
        return rng.uniform(-a, a, size=(n, 3))
    if kind == "task":
        return rng.uniform(TASK_RANGE["low"], TASK_RANGE["high"], size=(n, 3))
    raise ValueError(f"unknown command set {kind!r}; sets: {SETS}")


def track(gait: Gait, command: np.ndarray) -> dict:
    """Errors of one held command (a fresh robot on a flat floor)."""
    import mujoco

    model = mujoco.MjModel.from_xml_string(gait.robot_xml)
    data = mujoco.MjData(model)
    home = model.keyframe("home")
    data.qpos[:], data.ctrl[:] = home.qpos, home.ctrl
    mujoco.mj_forward(model, data)
    ctl = GaitController(gait, model, data)
    trunk = model.body("trunk").id
    dt = gait.config.ctrl_dt
    v_err, w_err = [], []
    fell = False
    for k in range(int(round((WARMUP_S + MEASURE_S) / dt))):
        ctl.step(command)
        if data.xpos[trunk][2] < TRUNK_MIN_Z or data.xmat[trunk].reshape(3, 3)[2, 2] < MIN_UP_Z:
            fell = True
            break
        if k * dt >= WARMUP_S:
            obs = ctl.observation(command)
            v_err.append(float(np.linalg.norm(obs[0:2] - command[0:2])))
            w_err.append(abs(float(obs[5] - command[2])))
    return {"command": [round(float(c), 4) for c in command], "fell": fell,
            "v_err": None if fell else float(np.mean(v_err)), "yaw_rate_err": None if fell else float(np.mean(w_err))}


def tracking_report(gait: Gait, n: int = 32, seed: int = 0) -> dict:
    """Per command set: mean and median errors over the commands that did not fall, and the fall count."""
    out = {"warmup_s": WARMUP_S, "measure_s": MEASURE_S, "seed": seed, "sets": {}}
    for kind in SETS:
        rows = [track(gait, c) for c in held_out_commands(gait, kind, n, seed)]
        ok = [r for r in rows if not r["fell"]]
        commands = np.array([r["command"] for r in rows])
        # what a robot that stood still would score: the commands' own sizes
        summary = {"n": len(rows), "falls": len(rows) - len(ok),
                   "standing_still": {"v_err": round(float(np.mean(np.linalg.norm(commands[:, :2], axis=1))), 4),
                                      "yaw_rate_err": round(float(np.mean(np.abs(commands[:, 2]))), 4)}}
        for key in ("v_err", "yaw_rate_err"):
            values = np.array([r[key] for r in ok]) if ok else np.array([np.nan])
            summary[key] = {"mean": round(float(np.mean(values)), 4), "median": round(float(np.median(values)), 4),
                            "p90": round(float(np.percentile(values, 90)), 4)}
        out["sets"][kind] = {"summary": summary, "commands": rows}
    return out


def main(argv=None) -> None:
    """``python -m more_plugins.quadruped.gait.tracking --gait DIR --out FILE``: measure a gait (an export directory
    or ``zoo:REF``) and write the report, with the code fingerprint taken before measuring, to FILE (new)."""
    import argparse
    import json
    from pathlib import Path

    from more_framework.plugin_api import code_fingerprint, environment_info, write_text_atomic

    from ..task import QuadrupedTask
    from .controller import load_gait

    parser = argparse.ArgumentParser(description=main.__doc__.splitlines()[0])
    parser.add_argument("--gait", required=True)
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--commands", type=int, default=64, help="held-out commands per set")
    args = parser.parse_args(argv)
    if args.out.exists():
        raise SystemExit(f"{args.out} exists; give a new file")
    code = code_fingerprint([QuadrupedTask])
    code.pop("files", None)  # the per-file digests stay in zoo entries; a training record keeps the commit and sha256
    gait = load_gait(args.gait)
    report = {"gait": args.gait, "digest": gait.digest, "trained": gait.config.trained, "code": code,
              "environment": environment_info(), "tracking": tracking_report(gait, n=args.commands)}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    write_text_atomic(args.out, json.dumps(report, indent=1) + "\n")  # never replaces a file that appeared meanwhile
    print(json.dumps({k: v["summary"] for k, v in report["tracking"]["sets"].items()}, indent=1))


if __name__ == "__main__":
    main()
