"""The frozen Go1 gait at run time: Brax PPO's policy MLP in numpy, fed the observation Playground's joystick task
builds, driving plain MuJoCo (no JAX).

A gait directory holds the files `export.py` writes: `config.json` (`GaitConfig`), `model.safetensors` (normaliser
and MLP) and `robot.xml` (the Go1 with the joystick task's run-time settings written in). In the zoo it is the entry
`quadruped/go1-gait`; `load_gait` takes a directory or a zoo entry (verified through its manifest).

Observation (48, Playground's `state` without its training noise): base linear velocity in the IMU frame (3),
gyro (3), gravity in the IMU frame (3), joint angles minus the default pose (12), joint velocities (12), the last
action (12: as Playground gives it, the action applied before the latest one, since its step builds the observation
before recording the step's action) and the command (v_x, v_y, yaw rate) (3). Action: 12 joint offsets in [-1, 1]; the PD targets are
`default_pose + action_scale * action`, held for `ctrl_dt / sim_dt` physics steps.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np

GAIT_FILES = ("config.json", "model.safetensors", "robot.xml")


@dataclasses.dataclass
class GaitConfig:
    env: str
    obs_layout: list
    action_size: int
    action_scale: float
    default_pose: list
    kp: float
    kd: float
    ctrl_dt: float
    sim_dt: float
    command_a: list
    policy_layers: list
    activation: str = "swish"
    output: str = "tanh(loc) of a tanh-normal"
    trained: dict = dataclasses.field(default_factory=dict)
    versions: dict = dataclasses.field(default_factory=dict)

    @property
    def obs_size(self) -> int:
        return sum(n for _, n in self.obs_layout)

    @property
    def n_substeps(self) -> int:
        return int(round(self.ctrl_dt / self.sim_dt))

    @classmethod
    def from_file(cls, path: Path) -> GaitConfig:
        raw = json.loads(Path(path).read_text())
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(raw) - known)
        if unknown:
            raise ValueError(f"{path}: unknown gait fields {unknown}; known: {sorted(known)}")
        return cls(**raw)


class GaitPolicy:
    """Brax's deterministic PPO policy: normalise, MLP with swish, ``tanh`` of the first ``action_size`` outputs."""

    def __init__(self, config: GaitConfig, tensors: dict[str, np.ndarray]):
        self.config = config
        self.obs_mean = np.asarray(tensors["obs_mean"], np.float32)
        self.obs_std = np.asarray(tensors["obs_std"], np.float32)
        n = len([k for k in tensors if k.startswith("layers.") and k.endswith(".weight")])
        self.weights = [np.asarray(tensors[f"layers.{i}.weight"], np.float32) for i in range(n)]
        self.biases = [np.asarray(tensors[f"layers.{i}.bias"], np.float32) for i in range(n)]
        if self.weights[0].shape[1] != config.obs_size:
            raise ValueError(f"gait MLP takes {self.weights[0].shape[1]} inputs, the config's layout has "
                             f"{config.obs_size}")
        hidden = [w.shape[0] for w in self.weights[:-1]]
        if hidden != list(config.policy_layers):
            raise ValueError(f"gait MLP hidden sizes {hidden} differ from the config's {config.policy_layers}")

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        x = (np.asarray(obs, np.float32) - self.obs_mean) / self.obs_std
        for w, b in zip(self.weights[:-1], self.biases[:-1], strict=True):
            x = x @ w.T + b
            x = x / (1.0 + np.exp(-x))  # swish
        out = x @ self.weights[-1].T + self.biases[-1]
        return np.tanh(out[..., : self.config.action_size])


@dataclasses.dataclass
class Gait:
    """A loaded gait: its config, policy and robot model text (and where it came from)."""

    config: GaitConfig
    policy: GaitPolicy
    robot_xml: str
    source: str
    digest: str | None = None


def load_gait(source: str | Path, zoo_root: str | Path | None = None) -> Gait:
    """A gait from a directory or a zoo reference (``zoo:quadruped/go1-gait@1``; the entry is verified)."""
    from safetensors.numpy import load_file

    digest = None
    text = str(source)
    path = Path(text)
    if text.startswith("zoo:"):
        import os

        from more_framework.plugin_api import ZooStore, find_path

        entry = ZooStore(find_path(zoo_root or os.environ.get("MORE_ZOO", "zoo"))).resolve(text)
        path, digest = entry.path, entry.digest
    missing = [f for f in GAIT_FILES if not (path / f).is_file()]
    if missing:
        raise FileNotFoundError(f"{path} is not a gait directory: missing {missing} (export.py writes them)")
    config = GaitConfig.from_file(path / "config.json")
    return Gait(config, GaitPolicy(config, load_file(str(path / "model.safetensors"))),
                (path / "robot.xml").read_text(), text, digest)


class GaitController:
    """Runs a gait on one MuJoCo model/data pair whose first free joint and 12 actuators are the Go1's."""

    def __init__(self, gait: Gait, model, data):
        import mujoco

        self.gait, self.model, self.data = gait, model, data
        c = gait.config
        self.default_pose = np.asarray(c.default_pose, float)
        # the two actions applied last, older first. Playground builds a step's observation before it records that
        # step's action, so the "last action" the policy sees is the one applied before the latest (zeros at first)
        self.applied = [np.zeros(c.action_size), np.zeros(c.action_size)]
        self._imu = model.site("imu").id
        self._sensor = {name: slice(model.sensor_adr[model.sensor(name).id],
                                    model.sensor_adr[model.sensor(name).id] + model.sensor_dim[model.sensor(name).id])
                        for name in ("local_linvel", "gyro")}
        if abs(model.opt.timestep - c.sim_dt) > 1e-12:
            raise ValueError(f"model timestep {model.opt.timestep} differs from the gait's sim_dt {c.sim_dt}")
        self._mujoco = mujoco

    def reset(self) -> None:
        n = self.gait.config.action_size
        self.applied = [np.zeros(n), np.zeros(n)]

    def observation(self, command: np.ndarray) -> np.ndarray:
        d = self.data
        gravity = d.site_xmat[self._imu].reshape(3, 3).T @ np.array([0.0, 0.0, -1.0])
        return np.concatenate([d.sensordata[self._sensor["local_linvel"]], d.sensordata[self._sensor["gyro"]],
                               gravity, d.qpos[7:19] - self.default_pose, d.qvel[6:18], self.applied[0],
                               np.asarray(command, float)]).astype(np.float32)

    def step(self, command: np.ndarray) -> None:
        """One control step (``ctrl_dt``): the gait's action for ``command``, held for the physics substeps."""
        action = self.gait.policy(self.observation(command)).astype(float)
        self.data.ctrl[:12] = self.default_pose + self.gait.config.action_scale * action
        for _ in range(self.gait.config.n_substeps):
            self._mujoco.mj_step(self.model, self.data)
        self.applied = [self.applied[1], action]
