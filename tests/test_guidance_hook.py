"""Sampler guidance is part of the plugin contract: a backbone's package registers its own through
``more_register_sampler_guidance``, DynaGuide runs on exactly the backbones that have one (the built-in ones are
registered the same way), and clashing or broken registrations are named."""

import json
import sys
from collections import Counter
from pathlib import Path

import pytest
import torch

from more_framework import hookimpl
from more_framework.plugin_api import EditMethod, GuidedPolicy, MethodOutput, Registry, SamplerGuidance
from more_framework.resolve import resolve_spec
from more_framework.spec.loader import SpecError, load_spec

ROOT = Path(__file__).resolve().parent.parent
SPEC = ROOT / "specs/push_t.yaml"
EXAMPLE = ROOT / "examples" / "more-mlp-policy"


class GradientStepPolicy(GuidedPolicy):
    """The example's deterministic MLP, steered: its predicted (normalised) chunk moved ``iterations`` gradient
    steps of size ``scale`` up the guidance metric."""

    calls: Counter | None = None

    @torch.no_grad()
    def predict_action_chunk(self, obs, generator=None):
        b = self.base
        cond, x = b._obs(obs), b.predict_normalized(obs)
        for _ in range(self.iterations):
            x = x + self.scale * self.guidance_grad(cond, x)
        if self.calls is not None:
            self.calls["guided_chunks"] += 1
        return b.executed_chunk(b.action_normalizer.unnormalize(x))


class MLPGuidance(SamplerGuidance):
    """mlp_policy: ``c_t`` is the normalised observation history, actions the normalised chunk (noised by a
    Gaussian of random scale), the final state the normalised last observation."""

    backbone = "mlp_policy"

    def __init__(self):
        self.calls: Counter = Counter()
        self.steered: list[GradientStepPolicy] = []

    def condition(self, base, obs):
        self.calls["condition"] += 1
        return base._obs(obs)

    def clean_actions(self, base, action):
        self.calls["clean_actions"] += 1
        return base.action_normalizer.normalize(action.float())

    def noised(self, base, x0, generator):
        self.calls["noised"] += 1
        sigma = torch.rand(x0.shape[0], 1, 1, generator=generator)
        return x0 + sigma * torch.randn(x0.shape, generator=generator)

    def final_state(self, base, obs):
        self.calls["final_state"] += 1
        x = torch.cat([obs[k][:, -1].float() for k in base.config.obs_keys], dim=-1)
        return base.obs_normalizer.normalize(x)

    def steer(self, base, dynamics, pos, neg, scale, alpha, iterations):
        self.calls["steer"] += 1
        policy = GradientStepPolicy(base, dynamics, pos, neg, scale, alpha, iterations)
        policy.calls = self.calls
        self.steered.append(policy)
        return policy


class _Plugin:
    """A plugin object (provider ``name``) whose hook registers the given sampler-guidance classes."""

    def __init__(self, name, *classes):
        self.__name__ = name
        self.classes = list(classes)

    @hookimpl
    def more_register_sampler_guidance(self):
        return self.classes


@pytest.fixture(scope="module")
def mlp_plugin():
    """The worked example's plugin module, imported from its folder (and forgotten again afterwards)."""
    before = set(sys.modules)
    sys.path.insert(0, str(EXAMPLE))
    try:
        import more_mlp_policy.plugin as plugin
    finally:
        sys.path.remove(str(EXAMPLE))
    yield plugin
    for name in set(sys.modules) - before:
        if name.startswith("more_mlp_policy"):
            del sys.modules[name]


@pytest.fixture(scope="module")
def push_t_mlp(mlp_plugin, tmp_path_factory):
    """Ten Push-T demonstrations and a tiny MLP base trained on them, saved as a checkpoint directory."""
    from more_framework.data.demos import generate_demos
    from more_framework.data.episodes import save_episodes
    from more_framework.data.windows import make_windows
    from more_plugins.push_t.task import PushTTask

    ws = tmp_path_factory.mktemp("guidance")
    task = PushTTask()
    eps, _ = generate_demos(task, {"left": 5, "right": 5}, seed=3)
    save_episodes(eps, ws / "demos", task="push_t", modes=list(task.modes))
    torch.manual_seed(0)
    backbone = mlp_plugin.MLPPolicyBackbone()
    policy = backbone.build({"hidden": 32, "layers": 2}, obs_shapes={"state": (5,)}, action_dim=2)
    w = make_windows(eps, policy.n_obs_steps, policy.horizon, obs_keys=["state"])
    policy.fit_normalizers(w.obs, w.action)
    opt = torch.optim.Adam(policy.trainable_parameters(), lr=1e-3)
    g = torch.Generator().manual_seed(0)
    for _ in range(100):
        loss = policy.bc_loss(w.batch(torch.randint(0, len(w), (64,), generator=g))).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
    (ws / "base").mkdir()
    backbone.save(policy.eval(), ws / "base")
    return ws, w


def _mlp_spec(ws: Path, registry: Registry, *overrides: str):
    return load_spec(SPEC, [
        "policy.backbone=mlp_policy", f"policy.checkpoint={ws / 'base'}", "features.name=mlp_chunk",
        "method.name=dynaguide", f"zoo={ws / 'zoo'}", f"data.dataset={ws / 'demos'}",
        "data.per_mode={left: 5, right: 5}", "targets=[[left]]", "eval.seeds=2", "eval.latency_repeats=2",
        "eval.record_rerun=false", "task.options.max_episode_steps=16", f"output_dir={ws / 'run'}", *overrides],
        registry=registry)


def test_builtin_guidance_is_registered_through_the_hook():
    reg = Registry()
    assert reg.names("sampler_guidance") == ["diffusion_policy", "pi05"] and not reg.broken
    assert reg.get("sampler_guidance", "pi05").provider == "more-framework"
    assert type(reg.guidance("diffusion_policy")).__name__ == "DDIMGuidance"
    assert type(reg.guidance("pi05")).__name__ == "FlowGuidance"
    # the old import path still works
    from more_plugins.methods.dynaguide.guidance import SamplerGuidance as old

    assert old is SamplerGuidance


def test_dynaguide_runs_with_guidance_a_plugin_registers(push_t_mlp, mlp_plugin):
    """A backbone without built-in guidance (the worked example's ``mlp_policy``) gains DynaGuide from a plugin
    registered at runtime: resolved, its dynamics model trained through the guidance, the targets evaluated with
    the steered policy the guidance built."""
    from more_framework.engine import run_spec

    ws, windows = push_t_mlp
    reg = Registry(extra_plugins=[mlp_plugin, _Plugin("mlp_guidance", MLPGuidance)])
    assert not reg.broken and "mlp_policy" in reg.names("sampler_guidance")
    guide = reg.guidance("mlp_policy")
    spec = _mlp_spec(ws, reg, "method.options={train_steps: 20, batch_size: 64, hidden: 32, layers: 2, "
                              "iterations: 2}")
    resolved = resolve_spec(spec, registry=reg, source="s.yaml")
    run_spec(spec, source="s.yaml", resolved=resolved)

    rep = json.loads((ws / "run" / "report.json").read_text())
    assert rep["method"] == "dynaguide" and rep["method_kind"] == "steered" and rep["backbone"] == "mlp_policy"
    ((ps,),) = [t["edited"]["per_seed"] for t in rep["targets"]]
    assert ps["n"] == 2 and ps["edit"]["positives"] > 0 and ps["edit"]["negatives"] > 0
    assert rep["prepare"]["0"]["dynamics_val_mse"] >= 0
    # every part of the registered guidance was used: reading the data, noising, steering, the guided rollouts
    assert {"condition", "clean_actions", "noised", "final_state", "steer", "guided_chunks"} <= set(guide.calls)
    assert guide.calls["steer"] == 1 and guide.calls["guided_chunks"] > 0

    (steered,) = guide.steered
    base = resolved.load_base()
    obs = {"state": windows.obs["state"][::7][:32]}
    a_base, a_steered = base.predict_action_chunk(obs), steered.predict_action_chunk(obs)
    assert a_steered.shape == a_base.shape and not torch.allclose(a_steered, a_base, atol=1e-4)
    # without guidance it is exactly the base policy
    plain = guide.steer(base, steered.dynamics, steered.pos, steered.neg, 0.0, steered.alpha, 1)
    torch.testing.assert_close(plain.predict_action_chunk(obs), a_base)
    # a small step goes up the guidance metric (toward the desired episodes' final states)
    from more_plugins.methods.dynaguide.dynamics import guidance_metric

    cond, x0 = base._obs(obs), base.predict_normalized(obs)
    step = GradientStepPolicy(base, steered.dynamics, steered.pos, steered.neg, 1e-3, steered.alpha, 1)
    x1 = x0 + 1e-3 * step.guidance_grad(cond, x0)
    with torch.no_grad():
        before = guidance_metric(steered.dynamics(cond, x0), steered.pos, steered.neg, steered.alpha)
        after = guidance_metric(steered.dynamics(cond, x1), steered.pos, steered.neg, steered.alpha)
    assert (after - before).mean() > 0


def test_dynaguide_on_a_backbone_without_guidance_names_those_with_it(push_t_mlp, mlp_plugin):
    ws, _ = push_t_mlp
    reg = Registry(extra_plugins=[mlp_plugin])
    with pytest.raises(SpecError) as e:
        resolve_spec(_mlp_spec(ws, reg), registry=reg, source="s.yaml")
    (line,) = [x for x in str(e.value).splitlines() if x.strip().startswith("-")]
    assert "method.name: method 'dynaguide' does not support backbone 'mlp_policy' (no sampler guidance is " \
           "registered for it; backbones with sampler guidance: diffusion_policy, pi05;" in line
    assert "more_register_sampler_guidance" in line
    # MoRE needs no guidance: the same spec resolves with it
    assert resolve_spec(_mlp_spec(ws, reg, "method.name=more"), registry=reg).method.name == "more"


class OtherDDIMGuidance(MLPGuidance):
    backbone = "diffusion_policy"


def test_two_guidances_for_one_backbone_are_refused_naming_both():
    reg = Registry(extra_plugins=[_Plugin("their_guidance", OtherDDIMGuidance)])
    (b,) = reg.broken
    assert "two plugins register sampler guidance for backbone 'diffusion_policy': more-framework (DDIMGuidance) " \
           "and their_guidance (OtherDDIMGuidance); uninstall one of them" == b.reason
    assert "diffusion_policy" not in reg.names("sampler_guidance") and "pi05" in reg.names("sampler_guidance")
    with pytest.raises(SpecError) as e:
        resolve_spec(load_spec(SPEC, ["method.name=dynaguide"], registry=reg), registry=reg, source="s.yaml")
    assert "method 'dynaguide' does not support backbone 'diffusion_policy' (two plugins register sampler " \
           "guidance for backbone 'diffusion_policy': more-framework (DDIMGuidance) and their_guidance" in str(e.value)
    # without the clash the shipped spec resolves with dynaguide
    assert resolve_spec(load_spec(SPEC, ["method.name=dynaguide"])).method.name == "dynaguide"


class Unfinished(SamplerGuidance):
    backbone = "mlp_policy"

    def condition(self, base, obs):
        return base._obs(obs)


class Nameless(MLPGuidance):
    backbone = ""


def test_broken_guidance_registrations_are_contained_and_named(mlp_plugin):
    reg = Registry(extra_plugins=[mlp_plugin, _Plugin("bad_guidance", MLPGuidance(), Unfinished, Nameless)])
    reasons = [b.reason for b in reg.broken]
    assert len(reasons) == 3 and all(b.provider == "bad_guidance" for b in reg.broken)
    assert "which is not a subclass of more_framework.plugin_api.guidance.SamplerGuidance" in reasons[0]
    assert "Nameless has no 'backbone'" in reasons[1]
    assert "Unfinished() failed: TypeError" in reasons[2] and "abstract" in reasons[2]
    assert reg.names("sampler_guidance") == ["diffusion_policy", "pi05"]
    problem = reg.guidance_problem("mlp_policy")
    assert "broken sampler guidance (not loaded): bad_guidance:" in problem and "\n" not in problem


class PiOnly(EditMethod):
    """A method written against the old API: a fixed list of backbones."""

    name = "pi_only"
    supported_backbones = ("pi05",)

    def apply(self, ctx, target, seed):
        return MethodOutput(ctx.base)


class _Methods:
    @hookimpl
    def more_register_methods(self):
        return [PiOnly]


def test_supported_backbones_of_the_old_api_still_decide():
    reg = Registry(extra_plugins=[_Methods()])
    with pytest.raises(SpecError, match=r"method.name: method 'pi_only' does not support backbone "
                                        r"'diffusion_policy' \(it supports: pi05\)$"):
        resolve_spec(load_spec(SPEC, ["method.name=pi_only"], registry=reg), registry=reg)
