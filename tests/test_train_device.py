"""`more train` on a device: the spec's ``device`` field, checked before any work, outside the snapshot's key."""

from pathlib import Path

import pytest
import torch

from more_framework.spec.loader import SpecError, load_yaml_model
from more_framework.spec.train_schema import TrainSpec

ROOT = Path(__file__).resolve().parent.parent
SPEC = ROOT / "specs" / "train" / "push_t_dp_base.yaml"


def test_a_device_that_is_not_one_is_refused_with_the_allowed_values():
    with pytest.raises(SpecError, match=r"device.*cpu, cuda, cuda:N .* or auto"):
        load_yaml_model(SPEC, TrainSpec, ["device=gpu"])


@pytest.mark.skipif(torch.cuda.is_available(), reason="needs a machine without a GPU")
def test_cuda_without_a_gpu_is_refused_before_any_work(tmp_path):
    from more_framework.training.run import run_training

    spec = load_yaml_model(SPEC, TrainSpec, ["device=cuda", f"dataset={tmp_path / 'absent'}",
                                             f"state_dir={tmp_path / 'state'}", f"output_dir={tmp_path / 'out'}"])
    with pytest.raises(SpecError, match=r"device: 'cuda' asked for, but torch .* finds no CUDA device"):
        run_training(spec)  # the dataset does not exist either: the device is refused first
    assert not (tmp_path / "state").exists() and not (tmp_path / "out").exists()


def test_the_device_is_not_part_of_the_snapshot_key():
    from more_framework.plugin_api.manager import default_registry
    from more_framework.training.run import _state_key, training_recipe

    cpu, auto = (load_yaml_model(SPEC, TrainSpec, [f"device={d}"]) for d in ("cpu", "auto"))
    recipe = training_recipe(cpu, default_registry().create("backbone", cpu.backbone.name)).recipe
    assert _state_key(cpu, recipe, "fp", [0, 1]) == _state_key(auto, recipe, "fp", [0, 1])
    other = load_yaml_model(SPEC, TrainSpec, ["seed=1"])
    assert _state_key(other, recipe, "fp", [0, 1]) != _state_key(cpu, recipe, "fp", [0, 1])


def test_auto_trains_where_torch_finds_a_device_and_publishes_cpu_tensors(tmp_path, train_tiny_base):
    from conftest import TINY_DP
    from safetensors import safe_open

    from more_framework.data.demos import generate_demos
    from more_framework.data.episodes import save_episodes
    from more_plugins.push_t.task import PushTTask

    task = PushTTask()
    eps, _ = generate_demos(task, {"left": 2, "right": 2}, seed=5)
    save_episodes(eps, tmp_path / "demos", task="push_t", modes=list(task.modes))
    report = train_tiny_base("push_t_dp_base", tmp_path, f"dataset={tmp_path / 'demos'}", f"backbone.config={TINY_DP}",
                             "training.steps=3", "training.warmup_steps=1", "eval.seeds=1", "device=auto",
                             "task.options.max_episode_steps=8")
    assert report["training"]["steps"] == 3 and report["spec"]["device"] == "auto"
    (weights,) = (tmp_path / "zoo" / "push_t" / "dp-base" / "v1").glob("*.safetensors")
    with safe_open(str(weights), "pt") as f:
        assert all(f.get_tensor(k).device.type == "cpu" for k in f.keys())
