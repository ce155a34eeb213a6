"""LeRobotDataset as editing and training data, on datasets written by the real LeRobot writer (v3.0 by lerobot
0.4.4, v2.1 by lerobot 0.3.3; tests/fixtures/lerobot/README.md says how they were made). What our reader returns is
compared with what LeRobot's own loader returned on the same files."""

import json
import os
import shutil
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np
import pytest
import torch
from safetensors.numpy import load_file

pytest.importorskip("av")
pytest.importorskip("pyarrow")

from more_framework.data.editing import build_editing_data  # noqa: E402
from more_framework.data.frames import EncodedImageFrames, VideoFrames  # noqa: E402
from more_framework.data.lerobot_episodes import check, load_lerobot_episodes  # noqa: E402
from more_framework.data.lerobot_format import open_layout  # noqa: E402
from more_framework.data.text import decode_instruction  # noqa: E402
from more_framework.data.windows import make_windows  # noqa: E402
from more_framework.engine import run_spec  # noqa: E402
from more_framework.resolve import SpecError  # noqa: E402
from more_framework.spec.loader import load_spec  # noqa: E402
from more_framework.spec.schema import LeRobotData  # noqa: E402
from more_framework.zoo.store import ZooStore  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
FIXTURES = ROOT / "tests" / "fixtures" / "lerobot"
MODES = ["handle_first", "blade_first"]
FEATURES = {"image": "observation.images.front", "wrist_image": "observation.images.wrist",
            "state": "observation.state"}
COLUMN = {"column": "handover_mode", "values": {"0": "handle_first", "1": "blade_first"}}
LAYOUTS = {"knife_v30": ("v3.0", 6), "knife_v21": ("v2.1", 4)}


def data_spec(name: str, **kw) -> LeRobotData:
    fields = {"source": "lerobot", "root": str(FIXTURES / name / "dataset"), "features": FEATURES,
              "states": "observation.environment_state", "modes": COLUMN, **kw}
    return LeRobotData(**{k: v for k, v in fields.items() if v is not None})


@pytest.mark.parametrize("name", sorted(LAYOUTS))
def test_reader_returns_what_lerobots_own_loader_returns(name):
    eps, summary = load_lerobot_episodes(data_spec(name), MODES)
    ref = load_file(str(FIXTURES / name / "reference.safetensors"))
    info = json.loads((FIXTURES / name / "reference.json").read_text())
    version, n = LAYOUTS[name]
    assert summary["format"] == f"LeRobotDataset {version}" == f"LeRobotDataset {info['codebase_version']}"
    assert len(eps) == n == info["episodes"] and sum(len(e) for e in eps) == info["frames"]
    # numeric columns: bit-identical, in LeRobot's frame order
    np.testing.assert_array_equal(np.concatenate([e.observations["state"] for e in eps]), ref["observation.state"])
    np.testing.assert_array_equal(np.concatenate([e.actions for e in eps]), ref["action"])
    np.testing.assert_array_equal(np.concatenate([e.states for e in eps]).astype(np.float32),
                                  ref["observation.environment_state"])
    ends = np.cumsum([len(e) for e in eps])
    assert [e.meta["episode_index"] for e in eps] == sorted(set(ref["episode_index"].reshape(-1).tolist()))
    assert np.array_equal(np.searchsorted(ends, np.arange(ends[-1]), side="right"), ref["episode_index"].reshape(-1))
    # modes: the per-frame column, mapped; the episodes alternate between them
    assert [e.annotation for e in eps] == [MODES[int(ref["handover_mode"].reshape(-1)[s])]
                                           for s in np.concatenate([[0], ends[:-1]])]
    assert [e.annotation for e in eps] == MODES * (n // 2)
    # the task text as the instruction observation
    assert {decode_instruction(e.observations["instruction"][0]) for e in eps} == set(info["tasks"])
    # camera frames: the mp4 (AV1) and the PNG frames decode to exactly what LeRobot's loader returned
    for i, e in enumerate(eps):
        for cam, key in (("front", "image"), ("wrist", "wrist_image")):
            frame = int(ref[f"image.{cam}.episode{i}.frame"])
            np.testing.assert_array_equal(e.observations[key][frame], ref[f"image.{cam}.episode{i}"])


def test_camera_frames_are_decoded_only_when_a_batch_reads_them():
    eps, _ = load_lerobot_episodes(data_spec("knife_v30"), MODES)
    video, png = eps[2].observations["image"], eps[2].observations["wrist_image"]
    assert isinstance(video, VideoFrames) and isinstance(png, EncodedImageFrames)
    w = make_windows(eps, n_obs_steps=2, horizon=4)
    streams = [e.observations[k] for e in eps for k in ("image", "wrist_image")]
    assert sum(s.decoded_frames for s in streams) == 0  # opening the dataset and cutting windows decode nothing
    assert w.obs["image"].shape == (len(w), 2, 64, 64, 3)
    pick = torch.tensor([3, len(w) - 1, 60])
    batch = w.batch(pick)["obs"]
    decoded = sum(s.decoded_frames for s in streams)
    assert 0 < decoded <= 2 * 2 * len(pick)  # at most the batch's frames of the two cameras
    # the same frames as decoding each episode whole
    for j, i in enumerate(pick.tolist()):
        e, t = int(w.episode[i]), int(w.step[i])
        for key in ("image", "wrist_image"):
            whole = np.asarray(eps[e].observations[key])
            np.testing.assert_array_equal(batch[key][j].numpy(), whole[[max(t - 1, 0), t]])
    # a subset stays lazy and reads the same windows
    sub = w.subset(w.mode == 1)
    assert type(sub.obs["image"]).__name__ == "WindowFrames" and len(sub) == int((w.mode == 1).sum())


def test_modes_from_a_mapping_file_or_from_the_labeler_alone(tmp_path):
    by_column, _ = load_lerobot_episodes(data_spec("knife_v21"), MODES)
    by_file, _ = load_lerobot_episodes(data_spec("knife_v21", modes={"mapping": "modes.json"}), MODES)
    assert [e.annotation for e in by_file] == [e.annotation for e in by_column]
    # no mode source: episodes unannotated; the task's geometry rule on the recorded privileged states agrees
    from more_plugins.knife_handover.task import KnifeHandoverTask

    bare, _ = load_lerobot_episodes(data_spec("knife_v21", modes=None), MODES)
    assert all(e.annotation is None for e in bare)
    task = KnifeHandoverTask()
    assert [task.geometry_mode(e) for e in bare] == [e.annotation for e in by_column]
    # a mapping file that names an unknown mode
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"0": "handle_first", "1": "sideways"}))
    with pytest.raises(ValueError, match="'sideways', which is not a mode"):
        load_lerobot_episodes(data_spec("knife_v21", modes={"mapping": str(bad)}), MODES)


def test_problems_are_named_before_any_frame_is_read(tmp_path):
    layout = open_layout(FIXTURES / "knife_v30" / "dataset")
    shapes = {"image": (64, 64, 3), "wrist_image": (64, 64, 3), "state": (6,), "instruction": (128,)}
    assert check(layout, data_spec("knife_v30"), MODES, shapes, 5) == []
    problems = check(layout, data_spec("knife_v30", features={**FEATURES, "image": "observation.images.top"},
                                       modes={"column": "episode_success"}), MODES, shapes, 7)
    assert any("data.features.image: the dataset has no feature 'observation.images.top'; it has "
               "observation.images.front" in p for p in problems)
    assert any("data.action: 'action' has 5 dimensions, the task's actions 7" in p for p in problems)
    assert any("data.modes.column: 'episode_success' is neither" in p for p in problems)
    swapped = check(layout, data_spec("knife_v30", features={**FEATURES, "image": "observation.state"}), MODES,
                    shapes, 5)
    assert swapped == ["data.features.image: 'observation.state' is [6] per frame, the task observes 'image' as "
                       "[64, 64, 3]"]
    long_task = check(layout, data_spec("knife_v30", tasks={"hand the knife to the person": "x" * 129}), MODES)
    assert len(long_task) == 1 and "129 bytes, instructions are at most 128" in long_task[0]
    with pytest.raises(ValueError, match="'frame_index' changes within episode 0"):
        load_lerobot_episodes(data_spec("knife_v30", modes={"column": "frame_index"}), MODES)
    with pytest.raises(ValueError, match="modes.values maps to \\['sideways'\\]"):
        load_spec(ROOT / "specs" / "knife_handover_lerobot.yaml", ["data.modes.values.1=sideways"])
    # a directory that is not a LeRobotDataset, and a truncated one
    with pytest.raises(ValueError, match="not a LeRobotDataset root"):
        open_layout(tmp_path)
    broken = tmp_path / "broken"
    shutil.copytree(FIXTURES / "knife_v21" / "dataset", broken)
    (broken / "data" / "chunk-000" / "episode_000002.parquet").unlink()
    with pytest.raises(ValueError, match="episode_000002.parquet: missing"):
        load_lerobot_episodes(data_spec("knife_v21", root=str(broken)), MODES)


def test_editing_data_from_a_lerobot_dataset_is_split_by_episode_and_mode():
    from more_framework.plugin_api.manager import default_registry

    class Horizon:  # the windows' sizes, as a π0.5 policy would ask for them
        n_obs_steps, horizon = 1, 10

    reg = default_registry()
    task = reg.create("task", "knife_handover", {})
    labeler = reg.create("labeler", "annotation", {})
    data = build_editing_data(task, labeler, Horizon(), data_spec("knife_v30"), MODES, seed=0)
    assert data.summary["episodes"] == {"handle_first": 3, "blade_first": 3}
    assert data.summary["val_episodes"] == {"handle_first": 1, "blade_first": 1}
    assert data.summary["dataset"]["format"] == "LeRobotDataset v3.0"
    assert set(data.train_episodes).isdisjoint(data.val_episodes)
    b = data.val.batch(torch.arange(2))
    assert b["obs"]["image"].shape == (2, 1, 64, 64, 3) and b["obs"]["image"].dtype == torch.uint8
    assert len(data.fingerprint) == 64


TINY = ("{image_keys: [image, wrist_image], image_size: 32, patch_size: 16, vision_width: 16, vision_depth: 1, "
        "vision_heads: 2, vision_mlp_dim: 32, vocab_size: 259, tokenizer_max_length: 76, max_state_dim: null, "
        "width: 32, depth: 1, mlp_dim: 64, num_heads: 2, num_kv_heads: 1, head_dim: 16, expert_width: 16, "
        "expert_depth: 1, expert_mlp_dim: 32, expert_num_heads: 2, expert_num_kv_heads: 1, expert_head_dim: 16, "
        "chunk_size: 10, n_action_steps: 5, max_action_dim: 8, num_inference_steps: 2}")


def test_train_and_edit_a_vla_from_a_lerobot_dataset(tmp_path, train_tiny_base):
    """`more train` on the LeRobotDataset, then the shipped LeRobot spec edits that base from the same dataset."""
    root = FIXTURES / "knife_v30" / "dataset"
    dataset = ("{source: lerobot, root: " + str(root) + ", features: {image: observation.images.front, "
               "wrist_image: observation.images.wrist, state: observation.state}, modes: {column: handover_mode, "
               "values: {'0': handle_first, '1': blade_first}}}")
    rep = train_tiny_base("knife_handover_pi05_base", tmp_path, f"dataset={dataset}", f"backbone.config={TINY}",
                          "training.steps=4", "training.batch_size=4", "training.warmup_steps=2",
                          "training.checkpoint_every=4", "eval.seeds=1", "task.options.max_episode_steps=10")
    prov = ZooStore(tmp_path / "zoo").resolve("knife_handover/pi05-base").provenance
    assert prov["data"]["episodes"] == {"handle_first": 3, "blade_first": 3}
    assert prov["data"]["dataset"]["root"] == str(root) and rep["zoo_entry"] == "knife_handover/pi05-base@1"
    spec = load_spec(ROOT / "specs" / "knife_handover_lerobot.yaml", [
        f"zoo={tmp_path / 'zoo'}", f"data.root={root}", "classifier.max_epochs=2", "edit.steps=4",
        "edit.val_every=2", "edit.batch_size=4", "eval.seeds=2", "eval.latency_repeats=2", "eval.record_rerun=false",
        "task.options.max_episode_steps=10", f"output_dir={tmp_path / 'run'}"])
    report = run_spec(spec).report
    assert report.editing_data["dataset"]["format"] == "LeRobotDataset v3.0"
    assert report.editing_data["episodes"] == {"handle_first": 3, "blade_first": 3}
    assert len(report.targets) == 1 and report.targets[0].target == ["handle_first"]
    edited = ZooStore(tmp_path / "zoo").resolve("knife_handover/pi05-lerobot-more-handle_first")
    assert edited.provenance["parent"]["ref"] == "knife_handover/pi05-base@1"
    assert edited.provenance["data"]["dataset"]["format"] == "LeRobotDataset v3.0"
    assert len(edited.provenance["data"]["fingerprint"]) == 64


def test_a_bad_lerobot_spec_fails_before_any_work(tmp_path):
    spec = load_spec(ROOT / "specs" / "knife_handover_lerobot.yaml", [
        f"output_dir={tmp_path / 'run'}", "data.features.image=observation.state"])
    with pytest.raises(SpecError, match="data.features.image: 'observation.state' is \\[6\\] per frame"):
        run_spec(spec)
    assert not (tmp_path / "run" / "report.json").exists()


@pytest.mark.parametrize("name", sorted(LAYOUTS))
def test_modes_from_an_episode_level_column(name, tmp_path):
    """A column of the episode metadata (v2.x: a key of meta/episodes.jsonl; v3.0: a column of
    meta/episodes/*.parquet), as a user adds after recording."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    root = tmp_path / "dataset"
    shutil.copytree(FIXTURES / name / "dataset", root)
    truth = json.loads((root / "modes.json").read_text())
    if name == "knife_v21":
        f = root / "meta" / "episodes.jsonl"
        rows = [json.loads(line) for line in f.read_text().splitlines()]
        f.write_text("".join(json.dumps({**r, "operator_mode": truth[str(r["episode_index"])]}) + "\n" for r in rows))
    else:
        f = next((root / "meta" / "episodes").glob("*/*.parquet"))
        t = pq.read_table(f)
        t = t.append_column("operator_mode", pa.array([truth[str(e)] for e in t["episode_index"].to_pylist()]))
        pq.write_table(t, f)
    eps, _ = load_lerobot_episodes(data_spec(name, root=str(root), modes={"column": "operator_mode"}), MODES)
    assert [e.annotation for e in eps] == [truth[str(e.meta["episode_index"])] for e in eps]
    assert "operator_mode" in open_layout(root).episodes[0].columns


def test_more_inspect_describes_a_dataset_from_its_metadata():
    from typer.testing import CliRunner

    from more_framework.cli import app

    r = CliRunner().invoke(app, ["inspect", str(FIXTURES / "knife_v30" / "dataset"), "--json"])
    assert r.exit_code == 0, r.output
    d = json.loads(r.output)
    assert d["format"] == "LeRobotDataset v3.0" and d["episodes"] == 6 and d["frames"] == 254
    assert d["features"]["observation.images.front"] == {"dtype": "video", "shape": [64, 64, 3]}
    assert d["mode_column_candidates"]["per_frame"] == ["handover_mode"]
    assert d["tasks"] == ["hand the knife to the person"]
