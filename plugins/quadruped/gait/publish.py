"""Publish an exported gait to the zoo (``quadruped/go1-gait``), with its training record and measured tracking.

    python -m more_plugins.quadruped.gait.publish --export runs/go1_gait_export --run results/training/go1_gait

Before anything is written: the export's files are loaded (the policy is rebuilt and replayed on the export's
reference observations and the robot model on its reference states, as the tests do) and the training run's files
are read. Then the tracking errors on held-out commands are measured in plain MuJoCo (``tracking``), and the entry
is published atomically (``ZooStore.publish``) with provenance written here only: kind ``gait``, the training
settings, every chunk's code state (taken when it started), the learning curve, the export's checks, the tracking
report, this command's code fingerprint and environment.
"""

from __future__ import annotations

import argparse
import json
import shutil
from pathlib import Path

import numpy as np

from .controller import GAIT_FILES, load_gait
from .export import replay
from .tracking import tracking_report

EXPORT_FILES = (*GAIT_FILES, "reference.safetensors", "export_check.json")
RUN_FILES = ("train.json", "params.json", "chunks.jsonl", "curve.jsonl")
CURVE_KEYS = ("env_steps", "wall_s", "chunk", "eval/episode_reward", "eval/episode_reward/tracking_lin_vel",
              "eval/episode_reward/tracking_ang_vel", "eval/avg_episode_length", "training/sps")
POLICY_TOL = 1e-4
OBS_TOL = 1e-5


def check_export(export: Path) -> dict:
    """Load the export and replay its references; a mismatch is refused (the run's files stay as they are)."""
    import mujoco
    from safetensors.numpy import load_file

    missing = [f for f in EXPORT_FILES if not (export / f).is_file()]
    if missing:
        raise SystemExit(f"{export}: missing {missing} (export.py writes them)")
    gait = load_gait(export)
    ref = load_file(str(export / "reference.safetensors"))
    policy_diff = float(np.max(np.abs(gait.policy(ref["obs"]) - ref["actions"])))
    model = mujoco.MjModel.from_xml_string(gait.robot_xml)
    states = replay(model, ref["ctrls"], ref["qpos0"], gait.config.n_substeps)
    state_diff = float(np.max(np.abs(states - ref["states"])))
    obs_diff = observation_diff(gait, model, ref)
    if policy_diff > POLICY_TOL or state_diff > 1e-9 or obs_diff > OBS_TOL:
        raise SystemExit(f"{export}: the export does not replay its references (policy {policy_diff:.3g}, "
                         f"states {state_diff:.3g}, observations {obs_diff:.3g})")
    return {"policy_max_abs_diff": policy_diff, "open_loop_max_abs_state_diff": state_diff,
            "closed_loop_max_abs_obs_diff": obs_diff}


def observation_diff(gait, model, ref: dict) -> float:
    """Largest difference between the observations Playground built in its own closed loop and the ones
    :class:`GaitController` builds from the same data (and the same actions applied before)."""
    import mujoco

    from .controller import GaitController

    data = mujoco.MjData(model)
    ctl = GaitController(gait, model, data)
    imu = model.site("imu").id
    worst = 0.0
    for k in range(1, len(ref["loop_obs"])):  # the reset's observation carries the reset's own random command
        data.qpos[:], data.qvel[:] = ref["loop_qpos"][k], ref["loop_qvel"][k]
        data.sensordata[:] = ref["loop_sensordata"][k]
        data.site_xmat[imu] = ref["loop_imu_xmat"][k].reshape(-1)
        zero = np.zeros(gait.config.action_size)
        ctl.applied = [ref["loop_action"][k - 2] if k >= 2 else zero, ref["loop_action"][k - 1] if k >= 1 else zero]
        worst = max(worst, float(np.max(np.abs(ctl.observation(ref["loop_command"]) - ref["loop_obs"][k]))))
    return worst


def read_run(run: Path) -> dict:
    missing = [f for f in RUN_FILES if not (run / f).is_file()]
    if missing:
        raise SystemExit(f"{run}: missing {missing} (a train_ppo output directory has them)")
    lines = lambda f: [json.loads(x) for x in (run / f).read_text().splitlines() if x.strip()]  # noqa: E731
    curve = [{k: r[k] for k in CURVE_KEYS if k in r} for r in lines("curve.jsonl")]
    params = json.loads((run / "params.json").read_text())
    return {"settings": json.loads((run / "train.json").read_text()), "chunks": lines("chunks.jsonl"),
            "curve": curve, "env_steps": params["env_steps"], "wall_s": params["wall_s"]}


def main(argv=None) -> None:
    from more_framework.plugin_api import ZooStore, code_fingerprint, environment_info, find_path

    from ..task import QuadrupedTask

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--export", type=Path, required=True, help="the directory export.py wrote")
    parser.add_argument("--run", type=Path, required=True, help="the train_ppo directory it was exported from")
    parser.add_argument("--zoo", default="zoo")
    parser.add_argument("--name", default="quadruped/go1-gait")
    parser.add_argument("--commands", type=int, default=64, help="held-out commands per set")
    args = parser.parse_args(argv)

    code = code_fingerprint([QuadrupedTask])
    environment = environment_info()
    replay = check_export(args.export)
    run = read_run(args.run)
    gait = load_gait(args.export)
    if gait.config.trained.get("env_steps") != run["env_steps"]:
        raise SystemExit(f"{args.export} holds a gait of {gait.config.trained.get('env_steps')} env steps, "
                         f"{args.run} is at {run['env_steps']}: export it again")
    tracking = tracking_report(gait, n=args.commands)
    summary = {k: v["summary"] for k, v in tracking["sets"].items()}
    provenance = {
        "kind": "gait",
        "backbone": None,
        "task": "quadruped",
        "parent": None,
        "spec": {"description": "Unitree Go1 joystick gait, Brax PPO in MuJoCo Playground "
                                f"({run['settings']['env']}), {run['env_steps'] / 1e6:.1f} M env steps on the CPU",
                 **run["settings"]},
        "training": {"env_steps": run["env_steps"], "wall_s": run["wall_s"], "chunks": run["chunks"],
                     "curve": run["curve"]},
        "export": {"check": json.loads((args.export / "export_check.json").read_text()), "replayed": replay},
        "code": code,
        "environment": environment,
        "metrics": {"tracking": summary},
        "tracking": tracking,
    }
    store = ZooStore(find_path(args.zoo))

    def write(directory: Path) -> None:
        for f in EXPORT_FILES:
            shutil.copy2(args.export / f, directory / f)

    entry = store.publish(args.name, write, provenance)
    print(json.dumps({"published": entry.ref, "tracking": summary}, indent=1))


if __name__ == "__main__":
    main()
