"""Export a Brax-PPO Go1 gait (a `train_ppo` run directory) into the files the quadruped task runs without JAX.

Runs where the training ran (the `quadruped-train` environment):

    python -m more_plugins.quadruped.gait.export --run results/training/go1_gait --out runs/go1_gait_export

writes into OUT (a new or empty directory):
  - `model.safetensors`: the observation normaliser (mean, std of the policy's 48 inputs) and the policy MLP
    (Brax's `hidden_i` kernels and biases),
  - `config.json`: everything that describes the controller (observation layout, action scale, default pose, PD gains,
    control and simulation steps, command range, layer sizes, activation, the versions it was trained with),
  - `robot.xml`: the Go1 of Playground's `Go1JoystickFlatTerrain`, with the settings that task changes at run time
    (simulation step, PD gains, joint damping, CCD iterations) written in, and the visual meshes left out (the body
    inertias are given explicitly, so the meshes never entered the dynamics; the collision primitives stay and are
    what is drawn),
  - `reference.safetensors`: the checks the quadruped plugin's tests replay: observations with Brax's deterministic
    actions for them, a control sequence with the MuJoCo states it gives on Playground's own model, and a stretch of
    Playground's own closed loop (MJX, no observation noise) with the data each observation was built from,
  - `export_check.json`: what was compared here and the differences found.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from more_plugins.quadruped.gait import train_ppo

OBS_LAYOUT = [["linvel", 3], ["gyro", 3], ["gravity", 3], ["joint_pos_offset", 12], ["joint_vel", 12],
              ["last_action", 12], ["command", 3]]
COMPARED_FIELDS = ("body_mass", "body_inertia", "body_ipos", "body_iquat", "body_pos", "body_quat", "dof_damping",
                   "dof_armature", "dof_frictionloss", "jnt_range", "actuator_gainprm", "actuator_biasprm",
                   "actuator_forcerange", "actuator_ctrlrange", "geom_size", "geom_friction", "geom_solimp",
                   "geom_solref", "geom_contype", "geom_conaffinity", "key_qpos", "sensor_adr")


def robot_spec(env, env_config):
    """Playground's Go1 as an MjSpec, with its run-time changes written in and no visual meshes."""
    import mujoco

    spec = mujoco.MjSpec.from_file(str(env.xml_path), assets=env._model_assets)
    for geom in list(spec.geoms):
        if geom.type == mujoco.mjtGeom.mjGEOM_MESH:
            spec.delete(geom)
    for mesh in list(spec.meshes):
        spec.delete(mesh)
    spec.option.timestep = env_config.sim_dt
    spec.option.ccd_iterations = 20
    for joint in spec.joints:
        if joint.type != mujoco.mjtJoint.mjJNT_FREE:
            damping = np.array(joint.damping)  # MuJoCo 4: [linear, ...] coefficients
            damping[0] = env_config.Kd
            joint.damping = damping
    for actuator in spec.actuators:
        gain = np.array(actuator.gainprm)
        gain[0] = env_config.Kp
        bias = np.array(actuator.biasprm)
        bias[1] = -env_config.Kp
        actuator.gainprm, actuator.biasprm = gain, bias
    return spec


def compare_models(ours, theirs) -> dict:
    out = {"nq": [ours.nq, theirs.nq], "nv": [ours.nv, theirs.nv], "nu": [ours.nu, theirs.nu],
           "timestep": [ours.opt.timestep, theirs.opt.timestep]}
    worst = {}
    for field in COMPARED_FIELDS:
        a, b = np.asarray(getattr(ours, field)), np.asarray(getattr(theirs, field))
        if field.startswith("geom_"):  # the meshes' geoms are gone: compare the rest, matched by name
            a, b = _by_geom_name(ours, theirs, field)
        worst[field] = float(np.max(np.abs(a.astype(float) - b.astype(float)))) if a.shape == b.shape else "shape"
    out["max_abs_diff"] = worst
    return out


def _by_geom_name(ours, theirs, field):
    import mujoco

    rows_a, rows_b = [], []
    for i in range(ours.ngeom):
        name = mujoco.mj_id2name(ours, mujoco.mjtObj.mjOBJ_GEOM, i)
        j = mujoco.mj_name2id(theirs, mujoco.mjtObj.mjOBJ_GEOM, name) if name else -1
        if j >= 0:
            rows_a.append(getattr(ours, field)[i])
            rows_b.append(getattr(theirs, field)[j])
    return np.array(rows_a), np.array(rows_b)


def replay(model, ctrls: np.ndarray, qpos0: np.ndarray, n_substeps: int) -> np.ndarray:
    import mujoco

    data = mujoco.MjData(model)
    data.qpos[:] = qpos0
    data.ctrl[:] = qpos0[7:]
    mujoco.mj_forward(model, data)
    states = []
    for ctrl in ctrls:
        data.ctrl[:] = ctrl
        for _ in range(n_substeps):
            mujoco.mj_step(model, data)
        states.append(np.concatenate([data.qpos, data.qvel]))
    return np.array(states)


def closed_loop_reference(env, infer, steps: int = 30, command=(0.6, 0.0, 0.0)) -> dict:
    """Playground's own closed loop without observation noise: Brax's deterministic policy holding ``command`` from a
    reset. Per step: the data the observation is built from (qpos, qvel, sensordata, the IMU's orientation), the
    observation the policy saw, and its action; the tests rebuild each observation from that data."""
    import jax
    import jax.numpy as jp

    env._config.noise_config.level = 0.0
    reset, step = jax.jit(env.reset), jax.jit(env.step)
    state = reset(jax.random.PRNGKey(0))
    info = dict(state.info)
    info["command"], info["steps_until_next_cmd"] = jp.array(command, jp.float32), jp.array(10 ** 6)
    state = state.replace(info=info)
    imu = env.mj_model.site("imu").id
    rows = {k: [] for k in ("qpos", "qvel", "sensordata", "imu_xmat", "obs", "action")}
    for k in range(steps):
        action, _ = infer(state.obs, jax.random.PRNGKey(k))
        for key, value in (("qpos", state.data.qpos), ("qvel", state.data.qvel), ("sensordata", state.data.sensordata),
                           ("imu_xmat", state.data.site_xmat[imu]), ("obs", state.obs["state"]), ("action", action)):
            rows[key].append(np.asarray(value, np.float64))
        state = step(state, action)
    out = {f"loop_{k}": np.array(v) for k, v in rows.items()}
    out["loop_command"] = np.array(command, np.float64)
    return out


def main(argv=None) -> None:
    import jax
    import mujoco
    from brax.training.acme import running_statistics
    from brax.training.agents.ppo import networks as ppo_networks
    from safetensors.numpy import save_file

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--run", type=Path, required=True, help="a train_ppo output directory")
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    if args.out.exists() and any(args.out.iterdir()):
        raise SystemExit(f"{args.out} is not empty")
    args.out.mkdir(parents=True, exist_ok=True)

    settings = json.loads((args.run / "train.json").read_text())
    normalizer, policy, _ = train_ppo.load_params(args.run)
    env, env_config = train_ppo.load_env(settings["command_a"])
    theirs = env.mj_model
    n_substeps = int(round(env_config.ctrl_dt / env_config.sim_dt))

    # the controller's files
    tensors = {"obs_mean": np.asarray(normalizer.mean["state"], np.float32),
               "obs_std": np.asarray(normalizer.std["state"], np.float32)}
    layers = sorted(policy["params"], key=lambda k: int(k.split("_")[1]))
    for i, name in enumerate(layers):
        tensors[f"layers.{i}.weight"] = np.asarray(policy["params"][name]["kernel"], np.float32).T.copy()
        tensors[f"layers.{i}.bias"] = np.asarray(policy["params"][name]["bias"], np.float32)
    save_file(tensors, str(args.out / "model.safetensors"))
    default_pose = np.asarray(theirs.keyframe("home").qpos[7:], float)
    meta = json.loads((args.run / "params.json").read_text())
    import importlib.metadata as md

    config = {
        "env": settings["env"], "obs_layout": OBS_LAYOUT, "action_size": int(theirs.nu),
        "action_scale": float(env_config.action_scale), "default_pose": default_pose.tolist(),
        "kp": float(env_config.Kp), "kd": float(env_config.Kd), "ctrl_dt": float(env_config.ctrl_dt),
        "sim_dt": float(env_config.sim_dt), "command_a": settings["command_a"],
        "policy_layers": settings["policy_layers"], "activation": "swish", "output": "tanh(loc) of a tanh-normal",
        "trained": {"env_steps": meta["env_steps"], "wall_s": meta["wall_s"], "chunks": meta["chunks"],
                    "ppo": settings["ppo"]},
        "versions": {p: md.version(p) for p in ("playground", "brax", "jax", "mujoco", "mujoco-mjx")},
    }
    (args.out / "config.json").write_text(json.dumps(config, indent=1) + "\n")

    spec = robot_spec(env, env_config)
    spec.compile()  # to_xml needs a compiled spec
    (args.out / "robot.xml").write_text(spec.to_xml())
    reloaded = mujoco.MjModel.from_xml_string((args.out / "robot.xml").read_text())

    # references: Brax's deterministic actions, and Playground's model stepped open loop
    network = ppo_networks.make_ppo_networks(
        {"state": (48,), "privileged_state": (123,)}, int(theirs.nu),
        preprocess_observations_fn=running_statistics.normalize,
        policy_hidden_layer_sizes=tuple(settings["policy_layers"]),
        value_hidden_layer_sizes=tuple(settings["value_layers"]), policy_obs_key="state",
        value_obs_key="privileged_state")
    infer = ppo_networks.make_inference_fn(network)((normalizer, policy), deterministic=True)
    rng = np.random.default_rng(args.seed)
    mean, std = tensors["obs_mean"], tensors["obs_std"]
    obs = (mean + std * rng.standard_normal((64, 48))).astype(np.float32)
    actions = np.stack([np.asarray(infer({"state": o, "privileged_state": np.zeros(123, np.float32)},
                                         jax.random.PRNGKey(0))[0]) for o in obs])
    qpos0 = np.asarray(theirs.keyframe("home").qpos, float)
    ctrls = default_pose + 0.3 * np.sin(np.linspace(0, 12, 150))[:, None] * rng.uniform(-1, 1, (1, 12))
    theirs_states = replay(theirs, ctrls, qpos0, n_substeps)
    ours_states = replay(reloaded, ctrls, qpos0, n_substeps)
    loop = closed_loop_reference(env, jax.jit(infer))
    save_file({"obs": obs, "actions": actions.astype(np.float32), "ctrls": ctrls, "qpos0": qpos0,
               "states": theirs_states, **loop}, str(args.out / "reference.safetensors"))

    check = {"code": train_ppo.code_state(), "run": str(args.run), "model": compare_models(reloaded, theirs),
             "open_loop_max_abs_state_diff": float(np.max(np.abs(ours_states - theirs_states))),
             "open_loop_steps": len(ctrls), "policy_samples": len(obs)}
    (args.out / "export_check.json").write_text(json.dumps(check, indent=1) + "\n")
    print(json.dumps(check, indent=1))


if __name__ == "__main__":
    main()
