"""Plugin discovery and resolution: built-ins and a separately installed third-party package both register
through the ``more_framework`` entry-point group."""

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

from more_framework.plugin_api.manager import PluginError, Registry
from more_framework.resolve import resolve_spec
from more_framework.spec.loader import SpecError, load_spec

ROOT = Path(__file__).resolve().parent.parent
EXAMPLE = ROOT / "examples" / "more-mlp-policy"


def test_builtins_register_through_entry_points():
    reg = Registry()
    assert "push_t" in reg.names("task")
    assert "diffusion_policy" in reg.names("backbone")
    assert "dp_action_reconstruction" in reg.names("feature_extractor")
    assert {"geometry", "annotation"} <= set(reg.names("labeler"))
    info = reg.get("backbone", "diffusion_policy")
    assert info.provider == "more-framework"


def test_unknown_name_lists_installed_plugins():
    reg = Registry()
    with pytest.raises(PluginError) as e:
        reg.get("labeler", "oracle")
    assert "no labeler plugin named 'oracle'" in str(e.value)
    assert "annotation, geometry" in str(e.value)


def test_bad_plugin_options_are_reported():
    with pytest.raises(PluginError, match="bad options for labeler plugin 'geometry'"):
        Registry().create("labeler", "geometry", {"colour": "red"})


@pytest.fixture(scope="module")
def example_site(tmp_path_factory):
    """Install the example third-party package (its own pyproject and entry point) into a private directory."""
    target = tmp_path_factory.mktemp("site")
    subprocess.run([sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--no-build-isolation",
                    "--no-index", "--target", str(target), str(EXAMPLE)], check=True)
    return target


def test_third_party_package_registers_via_entry_point(example_site, monkeypatch):
    monkeypatch.syspath_prepend(str(example_site))
    reg = Registry()
    info = reg.get("backbone", "mlp_policy")
    assert info.provider == "more-mlp-policy"
    assert reg.get("feature_extractor", "mlp_chunk").provider == "more-mlp-policy"
    assert "threshold" in reg.names("labeler")
    # the built-ins are still there
    assert "diffusion_policy" in reg.names("backbone")


def test_more_plugins_command_lists_third_party(example_site):
    env = dict(os.environ, PYTHONPATH=str(example_site), COLUMNS="200")
    r = subprocess.run([sys.executable, "-m", "more_framework.cli", "plugins"], capture_output=True, text=True,
                       env=env)
    assert r.returncode == 0, r.stderr
    out = r.stdout + r.stderr
    assert "mlp_policy" in out and "more-mlp-policy" in out
    assert "dp_action_reconstruction" in out


def test_incompatible_feature_extractor_fails_at_resolve(example_site, monkeypatch, tmp_path):
    monkeypatch.syspath_prepend(str(example_site))
    monkeypatch.chdir(ROOT)
    spec = load_spec("specs/push_t.yaml", ["policy.backbone=mlp_policy", f"policy.checkpoint={tmp_path}"])
    with pytest.raises(SpecError) as e:
        resolve_spec(spec, registry=Registry())
    msg = str(e.value)
    assert "features.name: feature extractor 'dp_action_reconstruction' does not support backbone 'mlp_policy'" \
        in msg
    assert "extractors for 'mlp_policy': mlp_chunk" in msg


def test_code_fingerprint_names_third_party_plugin_packages(example_site, monkeypatch):
    """A run's code fingerprint covers the plugin packages that took part, third-party ones included: their
    distribution, version and the sha256 of their sources."""
    import hashlib

    from more_framework.zoo.provenance import code_fingerprint

    monkeypatch.syspath_prepend(str(example_site))
    reg = Registry()
    backbone = reg.create("backbone", "mlp_policy")
    (fp,) = code_fingerprint([backbone])["plugins"]
    assert fp["distribution"] == "more-mlp-policy" and fp["version"] == "0.1.0"
    pkg = example_site / "more_mlp_policy"
    h = hashlib.sha256()
    for f in sorted(pkg.rglob("*.py")):
        if "__pycache__" not in f.parts:
            h.update(str(f.relative_to(pkg)).encode())
            h.update(f.read_bytes())
    assert fp["sha256"] == h.hexdigest()


BROKEN_PACKAGES = {
    # a hook with a wrong signature (pluggy refuses to register it)
    "bad_signature": "import more_framework\n\n@more_framework.hookimpl\ndef more_register_backbones(wrong_arg):\n"
                     "    return []\n",
    # a module that does not import
    "bad_import": "raise ImportError('needs a library that is not installed')\n",
    # a hook that returns something that is not a plugin class
    "bad_class": "import more_framework\n\n@more_framework.hookimpl\ndef more_register_tasks():\n"
                 "    return [object]\n",
}


@pytest.fixture(scope="module")
def broken_site(tmp_path_factory):
    """Three installed third-party packages, each broken in its own way."""
    target = tmp_path_factory.mktemp("broken_site")
    for name, code in BROKEN_PACKAGES.items():
        src = tmp_path_factory.mktemp(name)
        (src / name).mkdir()
        (src / name / "__init__.py").write_text(code)
        (src / "pyproject.toml").write_text(
            '[build-system]\nrequires = ["setuptools>=68"]\nbuild-backend = "setuptools.build_meta"\n'
            f'[project]\nname = "{name.replace("_", "-")}"\nversion = "0.0.1"\n'
            f'[project.entry-points.more_framework]\n{name} = "{name}"\n'
            f'[tool.setuptools]\npackages = ["{name}"]\n')
        subprocess.run([sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--no-build-isolation",
                        "--no-index", "--target", str(target), str(src)], check=True)
    return target


def test_broken_plugins_are_contained(broken_site, monkeypatch):
    monkeypatch.syspath_prepend(str(broken_site))
    reg = Registry()
    reasons = {b.provider: b.reason for b in reg.broken}
    assert set(reasons) == {"bad-signature", "bad-import", "bad-class"}
    assert "wrong_arg" in reasons["bad-signature"]
    assert "needs a library that is not installed" in reasons["bad-import"]
    assert "not a subclass" in reasons["bad-class"]
    assert all("\n" not in r for r in reasons.values())
    # every built-in still works
    assert "diffusion_policy" in reg.names("backbone") and "push_t" in reg.names("task")
    # asking for a plugin that is not there names the broken packages and why
    with pytest.raises(PluginError, match="broken plugins .*bad-import"):
        reg.get("backbone", "their_backbone")


def test_cli_works_beside_broken_plugins(broken_site):
    env = dict(os.environ, PYTHONPATH=str(broken_site), COLUMNS="250", MORE_PROGRESS="0")
    r = subprocess.run([sys.executable, "-m", "more_framework.cli", "plugins"], capture_output=True, text=True,
                       env=env)
    assert r.returncode == 0, r.stderr
    out = r.stdout + r.stderr
    assert "broken" in out and "bad-signature" in out and "diffusion_policy" in out
    assert "Traceback" not in out
    r = subprocess.run([sys.executable, "-m", "more_framework.cli", "spec", "validate", "specs/push_t.yaml"],
                       capture_output=True, text=True, env=env, cwd=ROOT)
    assert r.returncode == 0, r.stdout + r.stderr


# ------------------------------------------------------------------------- the worked example, end to end
def _more(site: Path, *args: str, cwd: Path) -> subprocess.CompletedProcess:
    """``more ARGS`` as a user of the installed example runs it: a fresh interpreter that finds the example only
    through its entry point in ``site``."""
    env = dict(os.environ, PYTHONPATH=str(site), MORE_PROGRESS="0", COLUMNS="200")
    return subprocess.run([sys.executable, "-m", "more_framework.cli", *args], capture_output=True, text=True,
                          env=env, cwd=cwd, timeout=900)


def test_worked_example_trains_and_edits_through_its_entry_point(example_site, tmp_path, monkeypatch):
    """The example package, installed, trains a tiny MLP base on a few Push-T demonstrations (`more train`) and
    MoRE edits it for each side (`more apply`): the zoo holds verified entries, the edits change the weights and
    not the inference cost."""
    import json

    import torch

    from more_framework.data.demos import generate_demos
    from more_framework.data.episodes import save_episodes
    from more_framework.eval.latency import count_flops
    from more_framework.zoo.store import ZooStore
    from more_plugins.push_t.task import PushTTask

    task = PushTTask()
    eps, _ = generate_demos(task, {"left": 5, "right": 5}, seed=3)
    save_episodes(eps, tmp_path / "demos", task="push_t", modes=list(task.modes))
    zoo = tmp_path / "zoo"
    (tmp_path / "train.yaml").write_text(f"""\
name: mlp_base
zoo: {zoo}
task: {{name: push_t, options: {{max_episode_steps: 24}}}}
backbone: {{name: mlp_policy, config: {{hidden: 32, layers: 2}}}}
dataset: {tmp_path / 'demos'}
training: {{steps: 60, batch_size: 32, checkpoint_every: 30}}
eval: {{seeds: 2}}
publish: {{name: push_t/mlp-base}}
state_dir: {tmp_path / 'train' / 'state'}
output_dir: {tmp_path / 'train'}
""")
    r = _more(example_site, "train", str(tmp_path / "train.yaml"), cwd=tmp_path)
    assert r.returncode == 0, r.stderr[-3000:]
    # the resolved recipe is printed with where each value comes from: the example names no EMA
    assert re.search(r"warmup_steps +100 +\(backbone mlp_policy\)", r.stderr), r.stderr
    assert re.search(r"ema_max_decay +0.9999 +\(framework default\)", r.stderr)
    assert re.search(r"steps +60 +\(spec\)", r.stderr)
    store = ZooStore(zoo)
    base_entry = store.resolve("push_t/mlp-base@1")
    store.verify(base_entry)
    prov = base_entry.provenance
    assert prov["kind"] == "base" and prov["backbone"] == "mlp_policy" and prov["training"]["steps"] == 60
    assert prov["training"]["recipe_sources"]["ema_power"] == "framework default"
    assert {(p["name"], p["distribution"]) for p in prov["code"]["plugins"]} >= {("mlp_policy", "more-mlp-policy")}

    (tmp_path / "edit.yaml").write_text(f"""\
name: mlp_edit
zoo: {zoo}
task: {{name: push_t, options: {{max_episode_steps: 24}}}}
policy: {{backbone: mlp_policy, checkpoint: "zoo:push_t/mlp-base@1"}}
features: {{name: mlp_chunk}}
labeler: {{name: annotation}}
data: {{source: demos, dataset: {tmp_path / 'demos'}, per_mode: {{left: 5, right: 5}}}}
modes: [left, right]
targets: [[left], [right]]
classifier: {{max_epochs: 3, feature_draws: 1}}
edit: {{gamma: 1.0, steps: 8, val_every: 4}}
eval: {{seeds: 3, latency_repeats: 3, record_rerun: false}}
publish: {{name: "push_t/mlp-{{method}}-{{target}}"}}
output_dir: {tmp_path / 'run'}
""")
    r = _more(example_site, "apply", str(tmp_path / "edit.yaml"), cwd=tmp_path)
    assert r.returncode == 0, r.stderr[-3000:]
    assert f"REPORT_JSON={tmp_path / 'run' / 'report.json'}" in r.stdout
    rep = json.loads((tmp_path / "run" / "report.json").read_text())
    assert [t["label"] for t in rep["targets"]] == ["left", "right"]
    for t in rep["targets"]:
        assert t["base"]["n"] == t["edited"]["n"] == 3
    assert rep["latency"]["architecture"]["same_network"] is True

    monkeypatch.syspath_prepend(str(example_site))
    backbone = Registry().create("backbone", "mlp_policy")
    base = backbone.load(base_entry.path)
    obs = {"state": torch.zeros(1, base.n_obs_steps, 5)}
    for side in ("left", "right"):
        entry = store.resolve(f"push_t/mlp-more-{side}")
        store.verify(entry)
        assert entry.provenance["parent"]["ref"] == "push_t/mlp-base@1"
        assert entry.provenance["target"] == [side] and entry.provenance["backbone"] == "mlp_policy"
        edited = backbone.load(entry.path)
        assert edited.state_dict().keys() == base.state_dict().keys()
        assert any(not torch.equal(a, b) for a, b in zip(edited.net.parameters(), base.net.parameters()))
        assert torch.equal(edited.obs_normalizer.mean, base.obs_normalizer.mean)  # normalisation is the base's
        assert count_flops(edited, obs) == count_flops(base, obs) > 0


def test_docs_minimal_backbone_is_the_worked_example():
    """docs/plugins.md shows the example package's files whole, as they are."""
    doc = (ROOT / "docs" / "plugins.md").read_text()
    shown = dict(re.findall(r"<!-- file: (\S+) -->\n```\w*\n(.*?)```\n<!-- /file -->", doc, re.S))
    assert set(shown) == {f"examples/more-mlp-policy/{f}" for f in
                          ("pyproject.toml", "more_mlp_policy/policy.py", "more_mlp_policy/plugin.py")}
    for rel, text in shown.items():
        assert text == (ROOT / rel).read_text(), f"docs/plugins.md shows another {rel}: paste the file again"
    # every other file of the package is a docstring at most
    others = [p for p in (EXAMPLE / "more_mlp_policy").glob("*.py") if p.name not in ("policy.py", "plugin.py")]
    assert [p.name for p in others] == ["__init__.py"] and len(others[0].read_text().splitlines()) == 1
