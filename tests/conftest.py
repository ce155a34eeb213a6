import os
import os
os.environ.setdefault("MUJOCO_GL", "egl")

import pytest
import torch

os.environ.setdefault("MORE_PROGRESS", "0")
torch.set_num_threads(min(2, torch.get_num_threads()))

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


@pytest.fixture
def project_root():
    return ROOT
