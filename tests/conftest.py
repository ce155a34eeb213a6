import os

import pytest
import torch

os.environ.setdefault("MORE_PROGRESS", "0")
os.environ.setdefault("MUJOCO_GL", "egl")  # MuJoCo renders offscreen on the CPU
torch.set_num_threads(min(2, torch.get_num_threads()))

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


@pytest.fixture
def project_root():
    return ROOT
