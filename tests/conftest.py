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
