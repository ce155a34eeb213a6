"""The plugin SDK: built-in plugins and the worked example import from ``more_framework`` only through
``more_framework.plugin_api`` (and ``hookimpl`` from ``more_framework``), everything they use is exported there, and
the base classes (PolicyConfig, Policy, Backbone's default build / save / load) behave as documented."""

import ast
import importlib
from pathlib import Path

import pytest

import more_framework.plugin_api as api

ROOT = Path(__file__).resolve().parents[1]
PLUGIN_SOURCES = sorted([*ROOT.glob("plugins/**/*.py"), *ROOT.glob("examples/**/*.py")])


def framework_imports(path: Path) -> list[tuple[int, str, tuple[str, ...]]]:
    """(line, module, names) of every import of ``more_framework`` in a file, at any depth (lazy ones included)."""
    out = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.ImportFrom) and node.module and node.module.split(".")[0] == "more_framework":
            out.append((node.lineno, node.module, tuple(a.name for a in node.names)))
        elif isinstance(node, ast.Import):
            out += [(node.lineno, a.name, ()) for a in node.names if a.name.split(".")[0] == "more_framework"]
    return out


def boundary_violations(path: Path) -> list[str]:
    bad = []
    for line, module, names in framework_imports(path):
        allowed = module == "more_framework.plugin_api" or (module == "more_framework" and set(names) <= {"hookimpl"})
        if not allowed:
            what = f"from {module} import {', '.join(names)}" if names else f"import {module}"
            bad.append(f"{path.relative_to(ROOT)}:{line}: {what}")
    return bad


def test_plugins_import_the_framework_only_through_plugin_api():
    assert PLUGIN_SOURCES, "no plugin sources found"
    bad = [v for p in PLUGIN_SOURCES for v in boundary_violations(p)]
    assert not bad, "built-in plugins must import from more_framework.plugin_api only (export what they need there):\n" \
                    + "\n".join(bad)


def test_the_check_catches_an_internal_import(tmp_path):
    f = ROOT / "plugins" / "_probe_boundary.py"
    try:
        f.write_text("from more_framework.data.windows import Windows\nimport more_framework.resolve\n"
                     "from more_framework import hookimpl\nfrom more_framework.plugin_api import Policy\n"
                     "def lazy():\n    from more_framework.progress import console\n")
        got = boundary_violations(f)
    finally:
        f.unlink()
    assert [g.split(": ", 1)[1] for g in got] == ["from more_framework.data.windows import Windows",
                                                  "import more_framework.resolve",
                                                  "from more_framework.progress import console"]


@pytest.mark.parametrize("name", api.__all__)
def test_every_export_resolves(name):
    assert getattr(api, name) is not None


def test_exports_are_the_framework_objects():
    """The SDK re-exports the framework's own objects (not copies), so isinstance checks and patches agree."""
    assert api.Windows is importlib.import_module("more_framework.data.windows").Windows
    assert api.train_policy is importlib.import_module("more_framework.training.trainer").train_policy
    with pytest.raises(AttributeError, match="no attribute 'not_exported'"):
        api.not_exported  # noqa: B018


# ---------------------------------------------------------------------------------------------- base classes
from dataclasses import dataclass  # noqa: E402

import torch  # noqa: E402


@dataclass
class TinyConfig(api.PolicyConfig):
    obs_dim: int
    action_dim: int
    n_obs_steps: int = 2
    horizon: int = 4
    n_action_steps: int = 2
    obs_keys: tuple[str, ...] = ("state",)
    widths: tuple[int, ...] | None = None
    type: str = "tiny"


class TinyPolicy(api.Policy):
    def __init__(self, config):
        super().__init__()
        self.config = config
        self.lin = torch.nn.Linear(config.obs_dim * config.n_obs_steps, config.horizon * config.action_dim)
        self.norm = api.RangeNormalizer(config.obs_dim)

    def predict_action_chunk(self, obs, generator=None):
        x = self.norm.normalize(obs["state"].float()).flatten(1)
        return self.executed_chunk(self.lin(x).view(-1, self.horizon, self.config.action_dim))


class TinyBackbone(api.Backbone):
    name = "tiny"
    policy_class = TinyPolicy
    config_class = TinyConfig


def test_policy_config_round_trip_and_unknown_keys():
    c = TinyConfig(obs_dim=3, action_dim=2, widths=(4, 8))
    d = c.to_dict()
    assert d["obs_keys"] == ["state"] and d["widths"] == [4, 8]  # JSON-ready
    assert TinyConfig.from_dict(d) == c  # lists read back as tuples, for tuple-typed fields only
    with pytest.raises(ValueError, match=r"unknown TinyConfig keys: \['hiden'\] \(known: .*'horizon'"):
        TinyConfig.from_dict({**d, "hiden": 3})


def test_policy_window_lengths_come_from_the_config_unless_set():
    p = TinyPolicy(TinyConfig(obs_dim=3, action_dim=2))
    assert (p.n_obs_steps, p.horizon, p.n_action_steps) == (2, 4, 2)
    p.n_action_steps = 1  # a policy written against the older API sets them itself: still allowed
    assert p.n_action_steps == 1 and p.config.n_action_steps == 2
    seq = torch.arange(4.0).view(1, 4, 1)
    assert p.executed_chunk(seq).flatten().tolist() == [1.0]  # from the current frame (index n_obs_steps - 1) on

    class NoConfig(api.Policy):
        pass

    with pytest.raises(AttributeError, match="has no attribute 'horizon'"):
        NoConfig().horizon  # noqa: B018


def test_backbone_default_build_save_load(tmp_path):
    bb = TinyBackbone()
    p = bb.build({"widths": [2]}, obs_shapes={"state": (3,), "extra": (1,)}, action_dim=2)
    assert p.config.obs_keys == ("extra", "state") and p.config.obs_dim == 4 and p.config.widths == (2,)
    p = bb.build({"obs_keys": ["state"]}, obs_shapes={"state": (3,), "extra": (1,)}, action_dim=2)
    with torch.no_grad():
        p.norm.low.fill_(-2.0)
        p.lin.weight.normal_()
    assert bb.save(p, tmp_path / "ck") == ["config.json", "model.safetensors"]
    q = bb.load(tmp_path / "ck")
    assert not q.training and q.config == p.config
    assert all(torch.equal(a, b) for a, b in zip(p.state_dict().values(), q.state_dict().values()))
    obs = {"state": torch.randn(5, 2, 3)}
    assert torch.equal(p.predict_action_chunk(obs), q.predict_action_chunk(obs))
    with pytest.raises(ValueError, match="observation key 'cam' not produced by the task"):
        bb.build({"obs_keys": ["cam"]}, obs_shapes={"state": (3,)}, action_dim=2)
    with pytest.raises(ValueError, match="tiny takes vector observations; 'img' has shape"):
        bb.build({}, obs_shapes={"img": (8, 8, 3)}, action_dim=2)


def test_backbone_default_load_refuses_other_checkpoints(tmp_path):
    import json

    bb = TinyBackbone()
    bb.save(bb.build({}, obs_shapes={"state": (3,)}, action_dim=2), tmp_path / "ck")
    cfg = json.loads((tmp_path / "ck" / "config.json").read_text())
    (tmp_path / "ck" / "config.json").write_text(json.dumps({**cfg, "type": "other"}))
    with pytest.raises(ValueError, match="holds a 'other' checkpoint, not 'tiny'"):
        bb.load(tmp_path / "ck")
    (tmp_path / "ck" / "config.json").write_text(json.dumps({**cfg, "obs_dim": 5}))
    with pytest.raises(ValueError, match="(?s)does not match its config: .*size mismatch for lin.weight"):
        bb.load(tmp_path / "ck")

    class Bare(api.Backbone):
        name = "bare"

    with pytest.raises(NotImplementedError, match="neither load\\(\\) nor declares policy_class"):
        Bare().load(tmp_path / "ck")


def test_every_built_in_policy_is_a_policy():
    from more_plugins.diffusion_policy.policy import DiffusionPolicy
    from more_plugins.methods.dynaguide.guidance import GuidedPolicy
    from more_plugins.pi05.policy import Pi05Policy

    assert all(issubclass(c, api.Policy) for c in (DiffusionPolicy, Pi05Policy, GuidedPolicy))
    bb = api.default_registry().get("backbone", "diffusion_policy").cls()
    p = bb.build({"down_dims": [8, 16]}, obs_shapes={"state": (5,)}, action_dim=2)
    assert isinstance(p, api.Policy) and (p.n_obs_steps, p.horizon, p.n_action_steps) == (2, 16, 8)
