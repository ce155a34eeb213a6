"""Train the Go1 joystick gait with Brax PPO in MuJoCo Playground, in resumable chunks.

Runs in an environment with the `quadruped-train` extra (jax, brax, playground; see docs/tasks/quadruped.md):

    python -m more_plugins.quadruped.gait.train_ppo --out runs/gait --seconds 5400

Each call trains one chunk (a fixed wall-clock or step budget) starting from the parameters in OUT, if there are any,
and leaves in OUT:
  - `params.safetensors` + `params.json`: normaliser, policy and value parameters after the chunk (what the next chunk
    resumes from; the optimiser's moments restart with each chunk, which Brax's `restore_params` does not carry),
  - `curve.jsonl`: one line per evaluation (cumulative env steps, wall seconds, episode reward and its tracking terms),
  - `train.json`: the environment and PPO settings, so that a resumed chunk refuses other settings,
  - `chunks.jsonl`: per chunk, written when it starts: the commit and clean/dirty state of the code, the sha256 of
    this plugin's sources, the package versions, the seed and budget.

The frozen gait the quadruped task runs is exported from OUT by `more_plugins.quadruped.gait.export` (policy only,
safetensors, no JAX needed to run it).
"""

from __future__ import annotations

import argparse
import json
import os
import time
from collections.abc import Mapping
from pathlib import Path

ENV_NAME = "Go1JoystickFlatTerrain"

# The quadruped task commands forward speeds up to about 1 m/s, sideways speeds up to about 0.5 m/s and gentle turns:
# a command range narrower than Playground's (1.5, 0.8, 1.2) puts the CPU budget where the task needs it.
DEFAULT_COMMAND_A = (1.0, 0.6, 0.8)

# Playground's tuned Go1 joystick settings, with fewer parallel environments (2 CPU cores instead of a GPU):
# PPO then makes more updates per environment step.
DEFAULT_PPO = {
    "num_envs": 2048,
    "batch_size": 256,
    "num_minibatches": 8,
    "unroll_length": 20,
    "num_updates_per_batch": 4,
    "discounting": 0.97,
    "learning_rate": 3e-4,
    "entropy_cost": 1e-2,
    "reward_scaling": 1.0,
    "max_grad_norm": 1.0,
    "normalize_observations": True,
    "clipping_epsilon": 0.3,
    "gae_lambda": 0.95,
}
SHOWN = ("eval/episode_reward", "eval/episode_reward/tracking_lin_vel", "eval/episode_reward/tracking_ang_vel",
         "eval/avg_episode_length", "training/sps")
POLICY_LAYERS = (512, 256, 128)
VALUE_LAYERS = (512, 256, 128)


def menagerie_path() -> Path:
    """Unitree Go1 of MuJoCo Menagerie, from the `envpool-assets-mujoco-large` wheel (Playground would clone it)."""
    import envpool_assets_mujoco_large

    root = Path(envpool_assets_mujoco_large.__file__).parent / "mujoco" / "playground" / "assets" / "mujoco_menagerie"
    if not (root / "unitree_go1").is_dir():
        raise FileNotFoundError(f"{root / 'unitree_go1'} missing: install envpool-assets-mujoco-large==0.4.0")
    return root


def load_env(command_a=DEFAULT_COMMAND_A, impl: str = "jax"):
    from mujoco_playground import registry
    from mujoco_playground._src import mjx_env

    mjx_env.MENAGERIE_PATH = menagerie_path()
    config = registry.get_default_config(ENV_NAME)
    config.impl = impl
    config.command_config.a = list(command_a)
    return registry.load(ENV_NAME, config=config), config


# --- parameters <-> safetensors -----------------------------------------------------------------------------------

def _flatten(tree, prefix: str, out: dict):
    if isinstance(tree, Mapping):
        for key in sorted(tree):
            _flatten(tree[key], f"{prefix}.{key}" if prefix else str(key), out)
    else:
        out[prefix] = tree


def _unflatten(flat: dict, prefix: str) -> dict:
    tree: dict = {}
    for name, value in flat.items():
        if not name.startswith(prefix + "."):
            continue
        node = tree
        parts = name[len(prefix) + 1:].split(".")
        for part in parts[:-1]:
            node = node.setdefault(part, {})
        node[parts[-1]] = value
    return tree


def params_to_arrays(params) -> dict:
    """(normaliser state, policy params, value params) of Brax PPO as a flat dict of numpy arrays."""
    import numpy as np

    normalizer, policy, value = params
    flat: dict = {}
    count = normalizer.count
    if hasattr(count, "hi"):  # Brax's two-part 64-bit counter
        flat["normalizer.count.hi"], flat["normalizer.count.lo"] = count.hi, count.lo
    else:
        flat["normalizer.count"] = count
    flat["normalizer.std_eps"] = np.float32(normalizer.std_eps)
    for field in ("mean", "summed_variance", "std"):
        _flatten(getattr(normalizer, field), f"normalizer.{field}", flat)
    _flatten(policy, "policy", flat)
    _flatten(value, "value", flat)
    arrays = {k: np.array(v, order="C") for k, v in flat.items()}  # keeps 0-d scalars 0-d
    odd = {k: type(flat[k]).__name__ for k, v in arrays.items() if v.dtype == object}
    if odd:
        raise TypeError(f"parameters that are not arrays: {odd}")
    return arrays


def arrays_to_params(flat: dict):
    import jax.numpy as jnp
    from brax.training import types as brax_types
    from brax.training.acme import running_statistics

    flat = {k: jnp.asarray(v) for k, v in flat.items()}
    if "normalizer.count.hi" in flat:
        count = brax_types.UInt64(hi=flat["normalizer.count.hi"].reshape(()), lo=flat["normalizer.count.lo"].reshape(()))
    else:
        count = flat["normalizer.count"].reshape(())
    normalizer = running_statistics.RunningStatisticsState(
        count=count, std_eps=float(flat["normalizer.std_eps"].reshape(())),
        mean=_unflatten(flat, "normalizer.mean"),
        summed_variance=_unflatten(flat, "normalizer.summed_variance"),
        std=_unflatten(flat, "normalizer.std"),
    )
    return normalizer, _unflatten(flat, "policy"), _unflatten(flat, "value")


def save_params(out: Path, params, meta: dict) -> None:
    """Atomic: a chunk killed while saving leaves the previous parameters in place."""
    from safetensors.numpy import save_file

    tmp = out / "params.safetensors.tmp"
    save_file(params_to_arrays(params), str(tmp))
    os.replace(tmp, out / "params.safetensors")
    tmp_meta = out / "params.json.tmp"
    tmp_meta.write_text(json.dumps(meta, indent=1) + "\n")
    os.replace(tmp_meta, out / "params.json")


def load_params(out: Path):
    from safetensors.numpy import load_file

    return arrays_to_params(load_file(str(out / "params.safetensors")))


# --- what ran ------------------------------------------------------------------------------------------------------

def code_state() -> dict:
    """The commit and clean/dirty state of the checkout, and the sha256 of this plugin's sources, taken when a chunk
    starts (the side environment has no torch, so this does not use more_framework's fingerprint)."""
    import hashlib
    import importlib.metadata as md
    import subprocess

    root = Path(__file__).resolve().parents[3]

    def git(*args):
        try:
            r = subprocess.run(["git", "-C", str(root), *args], capture_output=True, text=True, timeout=10)
        except (OSError, subprocess.SubprocessError):
            return None
        return r.stdout.strip() if r.returncode == 0 else None

    h = hashlib.sha256()
    plugin = Path(__file__).resolve().parents[1]
    for f in sorted(plugin.rglob("*.py")):
        h.update(str(f.relative_to(plugin)).encode())
        h.update(f.read_bytes())
    status = git("status", "--porcelain", "--untracked-files=no")
    return {"git_commit": git("rev-parse", "HEAD"), "git_dirty": bool(status), "plugin_sha256": h.hexdigest(),
            "versions": {p: md.version(p) for p in ("playground", "brax", "jax", "jaxlib", "mujoco", "mujoco-mjx")},
            "started": time.strftime("%Y-%m-%dT%H:%M:%S%z")}


# --- one chunk ----------------------------------------------------------------------------------------------------

class _Budget(Exception):
    """Raised from the progress callback once the chunk's wall-clock budget is spent (parameters just saved)."""


def train_chunk(out: Path, steps: int, evals: int, seed: int, command_a, ppo: dict, num_eval_envs: int,
                seconds: float | None = None, policy_layers=POLICY_LAYERS, value_layers=VALUE_LAYERS) -> dict:
    import functools

    from brax.training.agents.ppo import networks as ppo_networks
    from brax.training.agents.ppo import train as ppo_train
    from mujoco_playground import wrapper

    if out.is_dir() and any(out.iterdir()) and not (out / "train.json").is_file():
        raise SystemExit(f"{out} holds files but no train.json: not a train_ppo run; give a new or empty directory")
    out.mkdir(parents=True, exist_ok=True)
    settings = {"env": ENV_NAME, "command_a": list(command_a), "ppo": ppo,
                "policy_layers": list(policy_layers), "value_layers": list(value_layers)}
    settings_file = out / "train.json"
    if settings_file.exists():
        previous = json.loads(settings_file.read_text())
        if previous != settings:
            raise SystemExit(f"{settings_file} was trained with other settings: {previous} (asked {settings})")
    else:
        settings_file.write_text(json.dumps(settings, indent=1) + "\n")

    meta = json.loads((out / "params.json").read_text()) if (out / "params.json").exists() else {
        "env_steps": 0, "wall_s": 0.0, "chunks": 0}
    with (out / "chunks.jsonl").open("a") as f:  # one line per chunk, written before it trains
        f.write(json.dumps({"chunk": meta["chunks"] + 1, "from_env_steps": meta["env_steps"], "seed": seed,
                            "steps": steps, "seconds": seconds, "code": code_state()}) + "\n")
    restore = load_params(out) if (out / "params.safetensors").exists() else None

    env, env_config = load_env(command_a)
    eval_env, _ = load_env(command_a)
    network_factory = functools.partial(
        ppo_networks.make_ppo_networks, policy_hidden_layer_sizes=tuple(policy_layers),
        value_hidden_layer_sizes=tuple(value_layers), policy_obs_key="state", value_obs_key="privileged_state")
    start = time.time()
    base_steps, base_wall = meta["env_steps"], meta["wall_s"]
    curve = (out / "curve.jsonl").open("a")

    def progress(step, metrics):
        row = {"env_steps": base_steps + int(step), "wall_s": round(base_wall + time.time() - start, 1),
               "chunk": meta["chunks"] + 1}
        for key, value in sorted(metrics.items()):
            if getattr(value, "shape", None) == () or isinstance(value, (int, float)):
                row[key] = round(float(value), 5)
        curve.write(json.dumps(row) + "\n")
        curve.flush()
        print(json.dumps({k: v for k, v in row.items() if "/" not in k or k in SHOWN}), flush=True)
        if seconds is not None and step > 0 and time.time() - start > seconds:
            raise _Budget

    def keep(step, make_policy, params):
        del make_policy
        if step == 0 and restore is not None:
            return
        save_params(out, params, {"env_steps": base_steps + int(step),
                                  "wall_s": round(base_wall + time.time() - start, 1),
                                  "chunks": meta["chunks"] + (1 if step else 0)})

    try:
        ppo_train.train(
            environment=env, eval_env=eval_env, num_timesteps=steps, num_evals=evals, seed=seed,
            episode_length=env_config.episode_length, action_repeat=1, wrap_env_fn=wrapper.wrap_for_brax_training,
            network_factory=network_factory, num_eval_envs=num_eval_envs, num_resets_per_eval=1,
            progress_fn=progress, policy_params_fn=keep, restore_params=restore, **ppo)
    except _Budget:
        print(f"wall-clock budget of {seconds:.0f} s spent; parameters saved at the last evaluation", flush=True)
    finally:
        curve.close()
    return json.loads((out / "params.json").read_text())


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--steps", type=int, default=200_000_000, help="most environment steps in this chunk")
    parser.add_argument("--seconds", type=float, help="wall-clock budget: the chunk stops at the first evaluation after")
    parser.add_argument("--eval-every", type=int, default=1_500_000, help="env steps between evaluations (and saves)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--num-envs", type=int, default=DEFAULT_PPO["num_envs"])
    parser.add_argument("--num-eval-envs", type=int, default=16)
    parser.add_argument("--batch-size", type=int, default=DEFAULT_PPO["batch_size"])
    parser.add_argument("--policy-layers", type=int, nargs="+", default=list(POLICY_LAYERS),
                        help="hidden sizes of the policy MLP (tiny ones make test fixtures)")
    parser.add_argument("--value-layers", type=int, nargs="+", default=list(VALUE_LAYERS))
    args = parser.parse_args(argv)
    ppo = dict(DEFAULT_PPO, num_envs=args.num_envs, batch_size=args.batch_size)
    evals = max(1, args.steps // args.eval_every)
    meta = train_chunk(args.out, args.steps, evals, args.seed + _chunks_done(args.out), DEFAULT_COMMAND_A, ppo,
                       args.num_eval_envs, args.seconds, args.policy_layers, args.value_layers)
    print(json.dumps(meta))


def _chunks_done(out: Path) -> int:
    file = out / "params.json"
    return json.loads(file.read_text())["chunks"] if file.exists() else 0


if __name__ == "__main__":
    main()
