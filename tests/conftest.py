import os
from pathlib import Path

import pytest
import torch

os.environ.setdefault("MORE_PROGRESS", "0")
os.environ.setdefault("MUJOCO_GL", "egl")  # MuJoCo renders offscreen on the CPU
torch.set_num_threads(min(2, torch.get_num_threads()))

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
MANISKILL_MISSING = "mani-skill is not installed (pip install -c constraints/cpu.txt mani-skill==3.0.1)"


def pytest_configure(config):
    config.addinivalue_line("markers", "maniskill: runs the ManiSkill3 simulator (skipped without mani-skill)")


def pytest_collection_modifyitems(config, items):
    """Skip the tests marked ``maniskill`` where ManiSkill3 / SAPIEN are not installed, saying how to install them."""
    from more_plugins.maniskill_tasks.push_wall_env import maniskill_available

    if maniskill_available():
        return
    skip = pytest.mark.skip(reason=MANISKILL_MISSING)
    for item in items:
        if "maniskill" in item.keywords:
            item.add_marker(skip)


@pytest.fixture
def project_root():
    return ROOT


@pytest.fixture(scope="session")
def train_tiny_base():
    """``more train`` at test scale: ``train_tiny_base(train_spec, ws, *overrides)`` runs
    ``specs/train/<train_spec>.yaml`` with the overrides, publishing into ``ws/zoo`` and keeping its training state
    and output under ``ws/<train_spec>/``; returns the run's report."""
    from more_framework.spec.loader import load_yaml_model
    from more_framework.spec.train_schema import TrainSpec
    from more_framework.training.run import run_training

    def train(train_spec: str, ws: Path, *overrides: str) -> dict:
        run_dir = ws / train_spec
        spec = load_yaml_model(Path(ROOT) / "specs" / "train" / f"{train_spec}.yaml", TrainSpec, [
            f"zoo={ws / 'zoo'}", f"state_dir={run_dir / 'state'}", f"output_dir={run_dir / 'train'}", *overrides])
        return run_training(spec)

    return train


#: a Diffusion Policy small enough to train in seconds (tests only)
TINY_DP = "{down_dims: [16, 32], diffusion_step_embed_dim: 16, n_groups: 4}"


@pytest.fixture(scope="session")
def tiny_push_t_ws(tmp_path_factory, train_tiny_base):
    """A workspace with 5 + 5 Push-T demonstrations (``demos/``) and a tiny base policy trained on them for 20 steps
    (``zoo/push_t/dp-base@1``)."""
    from more_framework.data.demos import generate_demos
    from more_framework.data.episodes import save_episodes
    from more_plugins.push_t.task import PushTTask

    ws = tmp_path_factory.mktemp("tiny_push_t")
    task = PushTTask()
    eps, _ = generate_demos(task, {"left": 5, "right": 5}, seed=3)
    save_episodes(eps, ws / "demos", task="push_t", modes=list(task.modes))
    train_tiny_base("push_t_dp_base", ws, f"dataset={ws / 'demos'}", f"backbone.config={TINY_DP}", "training.steps=20",
                    "training.warmup_steps=2", "training.checkpoint_every=10", "eval.seeds=1",
                    "task.options.max_episode_steps=8")
    return ws


@pytest.fixture(scope="session")
def bimodal_policy():
    """The bimodal toy Diffusion Policy of ``test_more_synthetic`` (up or down with equal probability), trained once."""
    from test_more_synthetic import train_bimodal_policy

    return train_bimodal_policy()
