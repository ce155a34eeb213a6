"""Episodes on disk, windows, and the labelers."""

import json

import numpy as np
import pytest
import torch

from more_framework.data.episodes import Episode, load_episodes, save_episodes
from more_framework.data.windows import make_windows
from more_plugins.labelers.annotation import AnnotationLabeler
from more_plugins.labelers.geometry import GeometryLabeler
from more_plugins.push_t.task import PushTTask


def ep(T, v, mode=None, success=True):
    return Episode({"state": np.full((T, 3), v, np.float32) + np.arange(T)[:, None]},
                   np.arange(T, dtype=np.float32)[:, None].repeat(2, 1) + v, np.zeros((T, 5)), success, mode)


def test_dataset_round_trip(tmp_path):
    eps = [ep(5, 0, "left"), ep(7, 100, "right", success=False)]
    save_episodes(eps, tmp_path / "d", task="push_t", modes=["left", "right"], info={"k": 1})
    back, meta = load_episodes(tmp_path / "d")
    assert [len(e) for e in back] == [5, 7]
    assert [e.annotation for e in back] == ["left", "right"]
    assert [e.success for e in back] == [True, False]
    assert np.array_equal(back[1].actions, eps[1].actions)
    assert meta["task"] == "push_t" and meta["info"] == {"k": 1}
    assert sorted(p.name for p in (tmp_path / "d").iterdir()) == ["episodes.safetensors", "meta.json"]


def test_windows_pad_with_first_and_last_step():
    w = make_windows([ep(5, 0)], n_obs_steps=2, horizon=4, modes=[1])
    assert len(w) == 5
    # window 0: obs (0, 0) padded before; actions 0,0,1,2 (starts one before t=0)
    assert w.obs["state"][0, :, 0].tolist() == [0.0, 0.0]
    assert w.action[0, :, 0].tolist() == [0.0, 0.0, 1.0, 2.0]
    # last window: actions run past the end and repeat the last one
    assert w.action[4, :, 0].tolist() == [3.0, 4.0, 4.0, 4.0]
    assert w.obs["state"][4, :, 0].tolist() == [3.0, 4.0]
    assert torch.all(w.mode == 1)


def test_annotation_labeler_from_dataset_and_files(tmp_path):
    task = PushTTask()
    eps = [ep(3, 0, "left"), ep(3, 0, "right"), ep(3, 0, None)]
    assert AnnotationLabeler().label(eps, task) == ["left", "right", None]
    (tmp_path / "l.csv").write_text("episode,mode\n0,right\n2,left\n")
    assert AnnotationLabeler(file=str(tmp_path / "l.csv")).label(eps, task) == ["right", None, "left"]
    (tmp_path / "l.json").write_text(json.dumps({"1": "left", "2": "none"}))
    assert AnnotationLabeler(file=str(tmp_path / "l.json")).label(eps, task) == [None, "left", None]
    (tmp_path / "bad.csv").write_text("episode,mode\n0,sideways\n")
    with pytest.raises(ValueError, match="'sideways', which is not a mode of 'push_t'"):
        AnnotationLabeler(file=str(tmp_path / "bad.csv")).label(eps, task)


def test_geometry_labeler_uses_the_task_rule():
    from more_framework.eval.rollout import run_expert

    task = PushTTask()
    eps = [run_expert(task, "right", 0), run_expert(task, "left", 1)]
    assert GeometryLabeler().label(eps, task) == ["right", "left"]
    eps[0].success = False
    assert GeometryLabeler(require_success=True).label(eps, task) == [None, "left"]


def test_learned_labeler_agrees_with_geometry_on_held_out_episodes(tmp_path):
    from more_framework.data.demos import generate_demos
    from more_plugins.labelers.learned import LearnedLabeler

    task = PushTTask()
    annotated, _ = generate_demos(task, {"left": 6, "right": 6}, seed=11)
    save_episodes(annotated, tmp_path / "annotated", task="push_t", modes=list(task.modes))
    held_out, _ = generate_demos(task, {"left": 10, "right": 10}, seed=12)
    for e in held_out:
        e.annotation = None  # the labeler must not see these labels
    lab = LearnedLabeler(dataset=str(tmp_path / "annotated"), per_mode=6, threshold=0.8)
    labels = lab.label(held_out, task)
    truth = GeometryLabeler().label(held_out, task)
    labeled = [(a, b) for a, b in zip(labels, truth) if a is not None]
    assert len(labeled) >= 16
    assert sum(a == b for a, b in labeled) / len(labeled) >= 0.95
    assert lab.report["annotated_episodes"] == {"left": 6, "right": 6}
    assert lab.report["cross_validated_accuracy"] >= 0.8
    # an unreachable confidence threshold leaves everything unlabeled
    assert all(m is None for m in LearnedLabeler(dataset=str(tmp_path / "annotated"), per_mode=6,
                                                 threshold=1.0).label(held_out, task))


def test_learned_labeler_keeps_annotations_of_its_training_subset():
    from more_plugins.labelers.learned import LearnedLabeler

    task = PushTTask()
    from more_framework.data.demos import generate_demos

    eps, _ = generate_demos(task, {"left": 4, "right": 4}, seed=13)
    for e in eps[2:4] + eps[6:]:
        e.annotation = None
    labels = LearnedLabeler(per_mode=2, threshold=0.5).label(eps, task)
    assert labels[0] == labels[1] == "left" and labels[4] == labels[5] == "right"
    with pytest.raises(ValueError, match="no annotated episode"):
        LearnedLabeler(per_mode=2).label(eps[2:4], task)
