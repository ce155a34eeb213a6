"""The plugin contract is checked before any work, with one short message per violation."""

import copy
import sys
from pathlib import Path

import pytest
import torch

from more_framework.plugin_api.contract import ContractError, check_contract
from more_framework.plugin_api.manager import default_registry
from more_framework.zoo.store import ZooStore

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module")
def push_t():
    reg = default_registry()
    task, backbone = reg.create("task", "push_t"), reg.create("backbone", "diffusion_policy")
    extractor = reg.create("feature_extractor", "dp_action_reconstruction")
    policy = backbone.load(ZooStore(ROOT / "zoo").resolve("push_t/dp-base@2").path)
    return task, backbone, extractor, policy


def test_the_built_in_backbones_pass(push_t):
    rep = check_contract(*push_t)
    text = "\n".join(rep.checks)
    assert "predict_action_chunk -> (2, 8, 2)" in text and "bc_loss -> (2,)" in text
    assert "save/load round trip" in text and "features -> (2, " in text
    assert "frozen_inputs -> none" in text  # a state-only Diffusion Policy has no frozen part to cache


def test_the_vla_passes():
    reg = default_registry()
    task, backbone = reg.create("task", "knife_handover"), reg.create("backbone", "pi05")
    policy = backbone.load(ZooStore(ROOT / "zoo").resolve("knife_handover/pi05-base@1").path)
    rep = check_contract(task, backbone, reg.create("feature_extractor", "vla_prefix_pool"), policy)
    assert any("bc_loss" in c for c in rep.checks)


class _Scalar(torch.nn.Module):
    """Wraps a policy and breaks one rule."""

    def __init__(self, inner, rule):
        super().__init__()
        self.inner, self.rule = inner, rule
        for a in ("n_obs_steps", "horizon", "n_action_steps", "config"):
            setattr(self, a, getattr(inner, a))

    def bc_loss(self, batch, generator=None):
        loss = self.inner.bc_loss(batch, generator=generator)
        return loss.mean() if self.rule == "scalar_loss" else loss

    def predict_action_chunk(self, obs, generator=None):
        a = self.inner.predict_action_chunk(obs, generator=generator)
        return a[:, :-1] if self.rule == "short_chunk" else a

    def editable_parameters(self):
        return [] if self.rule == "no_editable" else self.inner.editable_parameters()

    def trainable_group(self, name):
        return self.inner.trainable_group(name)


@pytest.mark.parametrize("rule, message", [
    ("scalar_loss", "bc_loss: expected the per-sample loss, a float tensor of shape (2,)"),
    ("short_chunk", "predict_action_chunk: expected a float tensor of shape (2, 8, 2)"),
    ("no_editable", "editable_parameters: expected a non-empty list of parameters"),
])
def test_a_broken_policy_is_named_with_what_was_expected(push_t, rule, message):
    task, backbone, extractor, policy = push_t
    with pytest.raises(ContractError) as e:
        check_contract(task, backbone, extractor, _Scalar(copy.deepcopy(policy), rule))
    assert message in str(e.value) and "backbone 'diffusion_policy' policy" in str(e.value)
    assert "\n" not in str(e.value)


def test_a_feature_extractor_with_the_wrong_shape_or_signature_is_named(push_t):
    task, backbone, extractor, policy = push_t

    class Unflattened(type(extractor)):
        name = "unflattened"

        def features(self, policy, batch, generator=None):
            return super().features(policy, batch, generator=generator).view(2, 1, -1)

    class NoGenerator(type(extractor)):
        name = "nogen"

        def features(self, policy, batch):
            return super().features(policy, batch)

    with pytest.raises(ContractError, match=r"feature extractor 'unflattened'.features: expected a float tensor of "
                                            r"shape \(2, F\)"):
        check_contract(task, backbone, Unflattened(), policy)
    with pytest.raises(ContractError, match="feature extractor 'nogen'.features: expected a `generator` keyword"):
        check_contract(task, backbone, NoGenerator(), policy)


def test_the_example_third_party_backbone_passes(push_t, tmp_path, monkeypatch):
    sys.path.insert(0, str(ROOT / "examples" / "more-mlp-policy"))
    try:
        from more_mlp_policy.plugin import MLPChunkFeatures, MLPPolicyBackbone
    finally:
        sys.path.pop(0)
    task = push_t[0]
    backbone = MLPPolicyBackbone()
    policy = backbone.build({}, obs_shapes={"state": (5,)}, action_dim=2)
    rep = check_contract(task, backbone, MLPChunkFeatures(), policy)
    assert any("save/load round trip" in c for c in rep.checks)
