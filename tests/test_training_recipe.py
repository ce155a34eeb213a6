"""The training recipe of ``more train``: validated like a spec, documented key by key, the source of every
value stated, the shipped specs' recipes unchanged; progress lines away from a terminal."""

import json
import re
from pathlib import Path

import pytest
import torch

from more_framework.spec.loader import SpecError, load_yaml_model
from more_framework.spec.train_schema import TrainSpec
from more_framework.training.recipe import SOURCE_BACKBONE, SOURCE_FRAMEWORK, SOURCE_SPEC, TrainRecipe, resolve_recipe

ROOT = Path(__file__).resolve().parent.parent
TRAIN_SPEC = ROOT / "specs" / "train" / "push_t_dp_base.yaml"


def _cli(*args: str) -> tuple[int, str]:
    from typer.testing import CliRunner

    from more_framework.cli import app

    r = CliRunner().invoke(app, list(args), env={"MORE_PROGRESS": "0", "COLUMNS": "250"})
    if r.exception is not None and not isinstance(r.exception, SystemExit):
        raise r.exception
    return r.exit_code, r.stdout + r.stderr


#: fields the schema gained later whose default is what every run did before them
LATER_DEFAULTS = {"mode": "closed_loop", "device": "cpu"}  # eval.mode; device (every shipped base trained on the CPU)


def _without_later_fields(dumped: dict, recorded: dict) -> dict:
    """``dumped`` without the fields the schema gained after ``recorded`` was written and that are unset (None) in
    it, or at the default that does what runs did before (``LATER_DEFAULTS``): an optional section added later
    (``eval.robustness``, ``eval.ray``) changes nothing a checkpoint was trained with. Every other field must be
    there and equal."""
    out = {}
    for k, v in dumped.items():
        if k not in recorded:
            if v is None or (k in LATER_DEFAULTS and v == LATER_DEFAULTS[k]):
                continue
        elif isinstance(v, dict) and isinstance(recorded[k], dict):
            v = _without_later_fields(v, recorded[k])
        out[k] = v
    return out


@pytest.mark.parametrize("spec_path", sorted((ROOT / "specs" / "train").glob("*.yaml")), ids=lambda p: p.stem)
def test_shipped_train_specs_resolve_to_the_recipes_their_zoo_entries_record(spec_path):
    """The validated recipe changes nothing the shipped checkpoints were trained with: each training spec's
    resolved recipe (and the spec as provenance records it) equals what its latest zoo entry's provenance holds."""
    from more_framework.plugin_api.manager import default_registry
    from more_framework.training.run import training_recipe

    spec = load_yaml_model(spec_path, TrainSpec)
    from more_framework.zoo.store import ZooStore

    prov = ZooStore(ROOT / "zoo").resolve(spec.publish.name).provenance  # the latest version the spec published
    resolved = training_recipe(spec, default_registry().create("backbone", spec.backbone.name), str(spec_path))
    assert resolved.recipe.to_dict() == prov["training"]["recipe"]
    assert list(resolved.recipe.to_dict()) == list(prov["training"]["recipe"])
    dumped = _without_later_fields(spec.model_dump(mode="json"), prov["spec"])
    assert json.dumps(dumped, sort_keys=True) == json.dumps(prov["spec"], sort_keys=True)
    # the built-in backbones name every key but the two that never change the weights
    assert {k for k, s in resolved.sources.items() if s == SOURCE_FRAMEWORK} <= {"checkpoint_every", "log_every"}


@pytest.mark.parametrize("override, expected", [
    ("training.epochs=3", "training.epochs: unknown key; allowed keys here: batch_size, betas, checkpoint_every, "
                          "ema_max_decay, ema_power, log_every, lr, steps, warmup_steps, weight_decay"),
    ("training.steps=many", "training.steps: Input should be a valid integer"),
    ("training.steps=2.5", "training.steps: Input should be a valid integer, got a number with a fractional part"),
    ("training.steps=0", "training.steps: Input should be greater than or equal to 1 (got 0)"),
    ("training.batch_size=true", "training.batch_size: a number is expected, not True"),
    ("training.betas=[0.9,1.5]", "training.betas: each beta must be in [0, 1)"),
    ("training.lr=null", "training.lr: Input should be a valid number (got None)"),
])
def test_a_bad_recipe_key_is_a_one_screen_spec_error(override, expected):
    with pytest.raises(SpecError) as e:
        load_yaml_model(TRAIN_SPEC, TrainSpec, [override])
    msg = str(e.value)
    assert msg.startswith(f"invalid spec {TRAIN_SPEC}:") and expected in msg, msg
    assert len(msg.splitlines()) <= 3


def test_cli_train_shows_a_bad_recipe_key_without_a_traceback_and_the_resolved_recipe_with_its_sources():
    rc, out = _cli("train", str(TRAIN_SPEC), "training.epochs=3")
    assert rc == 2 and "training.epochs: unknown key; allowed keys here" in out and "Traceback" not in out
    assert len(out.strip().splitlines()) <= 4
    rc, out = _cli("train", str(TRAIN_SPEC), "--show-recipe", "training.steps=7")
    assert rc == 0, out
    lines = {ln.split()[0]: ln for ln in out.splitlines() if ln.startswith("  ")}
    assert list(lines) == list(TrainRecipe.model_fields)
    assert lines["steps"].split()[1] == "7" and lines["steps"].endswith("(spec)")
    assert lines["ema_max_decay"].endswith("(backbone diffusion_policy)")
    assert lines["log_every"].endswith("(framework default)")
    rc, out = _cli("train", "--help")
    assert rc == 0 and "--show-recipe" in out
    for key in TrainRecipe.model_fields:
        assert key in out


def test_every_value_has_its_source_and_framework_defaults_are_stated():
    r = resolve_recipe("gru", {"steps": 2000, "lr": 1e-3}, {"lr": 3e-4, "batch_size": 16})
    assert r.recipe.lr == 3e-4 and r.recipe.steps == 2000 and r.recipe.batch_size == 16
    assert r.sources["lr"] == r.sources["batch_size"] == SOURCE_SPEC and r.sources["steps"] == SOURCE_BACKBONE
    # a backbone that does not name warm-up or EMA gets the framework's, and says so
    for k in ("warmup_steps", "ema_power", "ema_max_decay"):
        assert r.sources[k] == SOURCE_FRAMEWORK and getattr(r.recipe, k) == TrainRecipe.model_fields[k].default
    text = "\n".join(r.lines())
    assert "(backbone gru)" in text and "ema_max_decay     0.9999         (framework default)" in text


def test_a_bad_backbone_default_training_names_the_backbone():
    with pytest.raises(SpecError) as e:
        resolve_recipe("gru", {"learning_rate": 1e-3, "steps": "a few"}, {}, source="spec.yaml")
    msg = str(e.value)
    assert "backbone 'gru': default_training() -> learning_rate: unknown key; allowed keys here: batch_size" in msg
    assert "backbone 'gru': default_training() -> steps: Input should be a valid integer" in msg
    assert len(msg.splitlines()) == 3
    with pytest.raises(SpecError, match=r"must return a dict of recipe keys \(got list\)"):
        resolve_recipe("gru", [("lr", 1e-3)], {})


def test_train_recipe_stays_importable_from_the_trainer_and_validates():
    from more_framework.training.trainer import TrainRecipe as FromTrainer

    assert FromTrainer is TrainRecipe
    assert TrainRecipe(steps=2, warmup_steps=0).betas == (0.95, 0.999)
    assert TrainRecipe.from_dict({"betas": [0.9, 0.95]}).betas == (0.9, 0.95)
    with pytest.raises(SpecError, match="epochs: unknown key"):
        TrainRecipe.from_dict({"epochs": 3})


def test_the_docs_recipe_table_is_the_recipe():
    """docs/spec.md lists every key of TrainRecipe with its framework default, and nothing else."""
    text = (ROOT / "docs" / "spec.md").read_text()
    table = text.split("<!-- recipe-table")[1].split("<!-- /recipe-table -->")[0]
    rows = re.findall(r"^\| `(\w+)` \| (.+?) \| `(.+)` \|$", table, re.M)
    assert [k for k, _, _ in rows] == list(TrainRecipe.model_fields)
    for key, meaning, default in rows:
        assert json.loads(default) == json.loads(json.dumps(TrainRecipe().to_dict()[key])), key
        assert len(meaning) > 10


# ------------------------------------------------------------------------------------------------ progress
def test_progress_lines_away_from_a_terminal(monkeypatch, capsys):
    from more_framework.progress import progress_bar, progress_mode

    monkeypatch.delenv("MORE_PROGRESS", raising=False)
    monkeypatch.setenv("MORE_PROGRESS_INTERVAL", "0")
    assert progress_mode() == "lines"  # pytest's stderr is not a terminal
    with progress_bar(total=4, description="train x") as bar:
        bar.advance(1)
        bar.update(description="train x loss 0.5")
        bar.advance(3)
    err = capsys.readouterr().err.splitlines()
    assert err[0].startswith("train x: 1/4 (25%), 0:00 elapsed, ~0:00 left")
    assert err[1].startswith("train x loss 0.5: 4/4 (100%), 0:00 elapsed")
    assert len(err) == 2  # no last line that would repeat the one before
    with progress_bar(total=2, description="train y") as bar:
        bar.advance(2)
        bar.update(description="train y loss 0.1")
    assert capsys.readouterr().err.splitlines()[-1].startswith("train y loss 0.1: 2/2 (100%)")  # the last line
    # a bar that finishes within the interval writes nothing: no flood of short bars in a log
    monkeypatch.setenv("MORE_PROGRESS_INTERVAL", "30")
    with progress_bar(total=100, description="eval") as bar:
        for _ in range(100):
            bar.advance(1)
    assert capsys.readouterr().err == ""
    monkeypatch.setenv("MORE_PROGRESS", "0")
    monkeypatch.setenv("MORE_PROGRESS_INTERVAL", "0")
    with progress_bar(total=2, description="off") as bar:
        bar.advance(2)
    assert capsys.readouterr().err == ""


def test_training_writes_progress_lines_with_its_loss(monkeypatch, capsys):
    from more_framework.training.trainer import train_policy

    class Tiny(torch.nn.Module):
        def __init__(self):
            super().__init__()
            self.lin = torch.nn.Linear(2, 1)

        def bc_loss(self, batch, generator=None):
            return self.lin(batch).squeeze(-1) ** 2

    class Windows:
        def __len__(self):
            return 4

        def batch(self, idx):
            return torch.ones(len(idx), 2)

    monkeypatch.delenv("MORE_PROGRESS", raising=False)
    monkeypatch.setenv("MORE_PROGRESS_INTERVAL", "0")
    train_policy(Tiny(), Windows(), TrainRecipe(steps=4, batch_size=2, warmup_steps=0, log_every=2),
                 description="train tiny")
    err = capsys.readouterr().err.splitlines()
    assert err[0].startswith("train tiny: 1/4 (25%)")
    assert re.match(r"train tiny loss \d\.\d{4}: 4/4 \(100%\), ", err[-1])


def test_progress_lines_of_a_resumed_bar_count_the_rate_from_the_resume(monkeypatch, capsys):
    from more_framework.progress import progress_bar

    class Clock:  # a step takes 10 s
        now = 0.0

        @classmethod
        def monotonic(cls):
            return cls.now

    monkeypatch.setattr("more_framework.progress.time", Clock)
    monkeypatch.delenv("MORE_PROGRESS", raising=False)
    monkeypatch.setenv("MORE_PROGRESS_INTERVAL", "5")
    with progress_bar(total=1000, description="train") as bar:
        bar.update(completed=900)
        Clock.now = 10.0
        bar.advance(1)
    (line,) = capsys.readouterr().err.splitlines()
    # the 900 steps of before are not this run's progress: 99 steps left at 10 s each
    assert line == "train: 901/1000 (90%), 0:10 elapsed, ~16:30 left", line
