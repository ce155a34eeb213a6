"""Plugin discovery and resolution: built-ins and a separately installed third-party package both register
through the ``more_framework`` entry-point group."""

import os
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
