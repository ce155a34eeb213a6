"""The spec's ``runtime`` section (device, dtype, gradient checkpointing, trainable parts, LoRA) and the π0.5
checkpoint-against-task check of ``more spec validate``, at tiny scale on the CPU.

What is checked: runtime errors are spec errors before any work (a CUDA device without one included); the
defaults are today's edit (the base policy itself, nothing finalized); a bfloat16 edit trains in bfloat16 and
comes back in the checkpoint's own dtype with the base's tensors where it trained nothing; a bfloat16 checkpoint
is published in bfloat16; gradient checkpointing gives the same losses and gradients and does recompute; LoRA
trains adapters only, merges into base-shaped weights and changes the actions; ``trainable`` groups restrict what
changes; a mismatching π0.5 checkpoint is refused with one line per mismatch; the GPU benchmark runs at tiny scale.
"""

import copy
import json
import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch
from safetensors.torch import load_file, save_file

from more_framework.inspect import read_safetensors_header
from more_framework.plugin_api.contract import check_runtime_policy
from more_framework.plugin_api.interfaces import Task
from more_framework.resolve import resolve_spec
from more_framework.runtime import (
    finalize_policy,
    needs_finalize,
    prepare_policy,
    resolve_device,
    runtime_state,
    saved_dtypes,
    torch_dtypes,
)
from more_framework.spec.loader import SpecError, load_spec, spec_to_dict
from more_framework.spec.schema import RuntimeSection
from more_plugins.pi05.backbone import Pi05Backbone
from more_plugins.pi05.config import Pi05Config
from more_plugins.pi05.features import VLAPrefixPool
from more_plugins.pi05.policy import Pi05Policy

#: the tiny base these tests train into their own zoo (the shipped spec names the repository zoo's version)
TINY_BASE = "policy.checkpoint=zoo:push_t/dp-base@1"

ROOT = Path(__file__).resolve().parent.parent
PUSH_T = ROOT / "specs" / "push_t.yaml"
KNIFE = ROOT / "specs" / "knife_handover.yaml"
NO_CUDA = not torch.cuda.is_available()


def tiny_policy(seed: int = 0, **kw) -> Pi05Policy:
    """A tiny π0.5 with random weights everywhere (the init closes the adaRMS gates, which would hide the prefix)."""
    torch.manual_seed(seed)
    policy = Pi05Policy(Pi05Config.tiny(**kw))
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for p in policy.parameters():
            p.copy_(torch.randn(p.shape, generator=g) * 0.2)
    return policy.eval()


def tiny_batch(cfg: Pi05Config, b: int = 3, seed: int = 0) -> dict:
    from more_framework.data.text import encode_instruction

    g = torch.Generator().manual_seed(seed)
    obs = {k: torch.randint(0, 256, (b, 1, 20, 24, 3), generator=g).to(torch.uint8) for k in cfg.image_keys}
    obs[cfg.state_key] = torch.rand(b, 1, cfg.state_dim, generator=g) * 2 - 1
    obs["instruction"] = torch.as_tensor(np.stack([encode_instruction("hand over the knife")] * b))[:, None]
    return {"obs": obs, "action": torch.randn(b, cfg.chunk_size, cfg.action_dim, generator=g)}


def edit(runtime_base, batch: dict, steps: int = 3, lr: float = 1e-2):
    """What an edit method does with ``ctx.base``: deep-copy it and train its editable parameters (AdamW)."""
    policy = copy.deepcopy(runtime_base).train()
    params = policy.editable_parameters()
    for p in policy.parameters():
        p.requires_grad_(False)
    for p in params:
        p.requires_grad_(True)
    opt = torch.optim.AdamW(params, lr=lr)
    for i in range(steps):
        loss = policy.bc_loss(batch, generator=torch.Generator().manual_seed(i)).mean()
        loss = loss + policy.prefix_features(batch["obs"]).float().pow(2).mean()  # a feature term, as MoRE's
        opt.zero_grad()
        loss.backward()
        opt.step()
    return policy.eval()


def actions(policy, batch: dict) -> torch.Tensor:
    return policy.predict_action_chunk(batch["obs"], generator=torch.Generator().manual_seed(0))


def changed_keys(a: torch.nn.Module, b: torch.nn.Module) -> list[str]:
    sa, sb = a.state_dict(), b.state_dict()
    return [k for k in sa if not torch.equal(sa[k], sb[k])]


def assert_base_network(edited, base) -> None:
    a, b = edited.state_dict(), base.state_dict()
    assert type(edited) is type(base)
    assert list(a) == list(b)
    assert all(a[k].shape == b[k].shape and a[k].dtype == b[k].dtype for k in a)


# ------------------------------------------------------------------------------------------------ the spec
def test_the_default_runtime_is_the_old_edit():
    spec = load_spec(PUSH_T)
    assert spec.runtime == RuntimeSection() and spec.runtime.is_default
    assert spec_to_dict(spec)["runtime"] == {"device": "cpu", "dtype": "float32", "gradient_checkpointing": False,
                                             "trainable": "editable", "lora": None, "threads": None}
    base = tiny_policy()
    assert prepare_policy(base, spec.runtime) is base  # the methods edit the base policy itself, as before
    assert not needs_finalize(spec.runtime, base, torch_dtypes(dict.fromkeys(base.state_dict(), "F32")))
    assert load_spec(PUSH_T, ["runtime.threads=1"]).runtime.is_default  # where it runs, not what the edit is
    threads = load_spec(PUSH_T, ["runtime.threads=1"]).runtime
    assert prepare_policy(base, threads) is base and not needs_finalize(threads, base, {})
    # the device alone changes nothing else either
    assert prepare_policy(base, RuntimeSection(device="auto")) is base
    assert resolve_device("auto") == torch.device("cuda" if torch.cuda.is_available() else "cpu")


@pytest.mark.parametrize("override, expected", [
    ("runtime.device=gpu", "runtime.device: device must be cpu, cuda, cuda:N (N = 0, 1, ...) or auto (got 'gpu')"),
    ("runtime.device=cuda:x", "runtime.device: device must be cpu, cuda, cuda:N"),
    ("runtime.dtype=fp8", "runtime.dtype: Input should be 'float32', 'bfloat16' or 'float16' (got 'fp8')"),
    ("runtime.lora={rank: 0}", "runtime.lora.rank: Input should be greater than or equal to 1 (got 0)"),
    ("runtime.lora={rnk: 4}", "runtime.lora.rnk: unknown key; allowed keys here: alpha, dropout, rank, "
                              "target_modules"),
    ("runtime.lora={rank: 4, dropout: 1.5}", "runtime.lora.dropout: Input should be less than 1"),
    ("runtime.trainable=[]", "runtime.trainable: trainable names at least one group"),
    ("runtime.trainable=[llm, llm]", "runtime.trainable: trainable lists a group twice"),
    ("runtime.gradient_checkpointing=maybe", "runtime.gradient_checkpointing: Input should be a valid boolean"),
    ("runtime.devices=cpu", "runtime.devices: unknown key; allowed keys here: device, dtype, gradient_checkpointing, "
                            "lora, threads, trainable"),
])
def test_runtime_errors_name_the_field_and_what_is_allowed(override, expected):
    with pytest.raises(SpecError) as e:
        load_spec(PUSH_T, [override])
    assert expected in str(e.value)


@pytest.mark.skipif(not NO_CUDA, reason="this machine has CUDA")
def test_a_cuda_device_without_cuda_is_refused_before_anything_is_loaded(monkeypatch):
    import more_framework.resolve as resolve

    def no_loading(*a, **k):
        raise AssertionError("resolution read the checkpoint's weights")

    monkeypatch.setattr(resolve.Resolved, "load_base", no_loading)
    with pytest.raises(SpecError) as e:
        resolve_spec(load_spec(PUSH_T, ["runtime.device=cuda"]))
    assert "runtime.device: 'cuda' asked for, but torch" in str(e.value) and "finds no CUDA device" in str(e.value)
    assert "use runtime.device=cpu, or auto" in str(e.value)
    monkeypatch.setattr("more_framework.runtime.cuda_count", lambda: 1)
    with pytest.raises(SpecError, match=r"'cuda:1' asked for, but torch finds 1 CUDA device\(s\) \(cuda:0"):
        resolve_spec(load_spec(PUSH_T, ["runtime.device=cuda:1"]))
    assert resolve_spec(load_spec(PUSH_T, ["runtime.device=auto"])).spec.runtime.device == "auto"


def test_what_the_backbone_cannot_do_is_refused_at_resolve():
    with pytest.raises(SpecError) as e:
        resolve_spec(load_spec(PUSH_T, ["runtime.trainable=action_expert", "runtime.gradient_checkpointing=true",
                                        "runtime.dtype=float16"]))
    msg = str(e.value)
    assert "runtime.trainable: backbone 'diffusion_policy' has no parameter group 'action_expert'; allowed: " \
           "editable, all, film, step_encoder, down, mid, up, final" in msg
    assert "runtime.gradient_checkpointing: backbone 'diffusion_policy' does not support it" in msg
    assert "runtime.dtype: float16 would train the weights themselves in half precision" in msg
    # π0.5 has the groups and checkpointing; float16 is allowed with LoRA (the adapters train in float32)
    r = resolve_spec(load_spec(KNIFE, ["runtime.trainable=[llm, action_expert]", "runtime.gradient_checkpointing=true",
                                       "runtime.dtype=float16", "runtime.lora={rank: 2}"]))
    assert r.spec.runtime.trainable_groups == ("llm", "action_expert")
    with pytest.raises(SpecError, match="has no parameter group 'experts'; allowed: editable, all, vision, "
                                        "projector, llm, action_expert"):
        resolve_spec(load_spec(KNIFE, ["runtime.trainable=experts"]))
    # an interpolation of weights stored in bfloat16 would be rounded away; with LoRA the adapters are float32
    with pytest.raises(SpecError, match="edit.interpolate: the interpolated weights would be rounded to "
                                        "runtime.dtype 'bfloat16'"):
        resolve_spec(load_spec(KNIFE, ["runtime.dtype=bfloat16", "edit.interpolate=0.5"]))
    resolve_spec(load_spec(KNIFE, ["runtime.dtype=bfloat16", "runtime.lora={rank: 2}", "edit.interpolate=0.5"]))


# ------------------------------------------------------------------------------------------------ dtype
def test_a_bfloat16_edit_trains_in_bfloat16_and_comes_back_as_the_base_network():
    base = tiny_policy()
    batch = tiny_batch(base.config)
    rt = prepare_policy(base, RuntimeSection(dtype="bfloat16"))
    assert rt is not base and runtime_state(rt) is not None
    assert {p.dtype for p in rt.parameters()} == {torch.bfloat16}
    assert rt.state_normalizer.offset.dtype == torch.float32  # statistics stay as they were loaded
    assert {p.dtype for p in base.parameters()} == {torch.float32}  # the base is untouched
    assert torch.isfinite(rt.bc_loss(batch, generator=torch.Generator().manual_seed(0))).all()
    edited = edit(rt, batch)
    assert {p.dtype for p in edited.editable_parameters()} == {torch.bfloat16}
    out = finalize_policy(edited, base, {})
    assert_base_network(out, base)
    assert "editable_parameters" not in out.__dict__ and runtime_state(out) is None
    changed = changed_keys(out, base)
    # the frozen vision tower is the base's own float32 tensors, not their bfloat16 rounding
    assert changed and not any(k.startswith("model.vision.") for k in changed)
    assert any(k.startswith("model.llm.layers.") for k in changed)
    # a trained tensor is the base's plus the change the edit made in bfloat16
    k = "model.llm.layers.0.mlp.down_proj.weight"
    delta = out.state_dict()[k] - base.state_dict()[k]
    assert out.state_dict()[k].dtype == torch.float32 and delta.abs().max() > 0 and torch.isfinite(delta).all()
    assert torch.isfinite(actions(out, batch)).all()


def test_a_bfloat16_checkpoint_is_published_in_bfloat16(tmp_path):
    src = tiny_policy()
    backbone = Pi05Backbone()
    backbone.save(src, tmp_path / "base")
    weights = tmp_path / "base" / "model.safetensors"
    sd = load_file(str(weights))
    save_file({k: v if "normalizer" in k else v.to(torch.bfloat16) for k, v in sd.items()}, str(weights),
              metadata={"format": "pt", "type": "pi05"})
    base = backbone.load(tmp_path / "base")  # the loader computes in float32
    assert {p.dtype for p in base.parameters()} == {torch.float32}
    file_dtypes = torch_dtypes(backbone.checkpoint_dtypes(tmp_path / "base"))
    assert file_dtypes["model.llm.layers.0.self_attn.q_proj.weight"] == torch.bfloat16
    assert file_dtypes["action_normalizer.scale"] == torch.float32
    runtime = RuntimeSection()  # today's runtime: the checkpoint's dtype still decides how it is saved
    assert needs_finalize(runtime, base, file_dtypes)
    batch = tiny_batch(base.config)
    out = finalize_policy(edit(prepare_policy(base, runtime), batch), base, file_dtypes)
    assert_base_network(out, base)
    assert changed_keys(out, base)
    for k, v in out.state_dict().items():  # evaluated as it is published: every value a bfloat16 one
        if file_dtypes.get(k) == torch.bfloat16:
            assert torch.equal(v, v.to(torch.bfloat16).float()), k
    with saved_dtypes(out, file_dtypes):
        backbone.save(out, tmp_path / "edited")
    assert {p.dtype for p in out.parameters()} == {torch.float32}  # back as it was
    header, _ = read_safetensors_header(tmp_path / "edited" / "model.safetensors")
    assert header["model.llm.layers.0.self_attn.q_proj.weight"].dtype == "BF16"
    assert header["state_normalizer.offset"].dtype == "F32"
    assert {k: v.dtype for k, v in header.items()} == {k: v.dtype for k, v in
                                                       read_safetensors_header(weights)[0].items()}
    again = backbone.load(tmp_path / "edited")
    assert all(torch.equal(a, b) for a, b in zip(again.state_dict().values(), out.state_dict().values()))


# ------------------------------------------------------------------------------------------------ checkpointing
def _loss_and_grads(policy, batch):
    policy.train()
    for p in policy.parameters():
        p.requires_grad_(True)
        p.grad = None
    loss = policy.bc_loss(batch, generator=torch.Generator().manual_seed(3)).mean()
    loss = loss + policy.prefix_features(batch["obs"]).pow(2).mean()
    loss.backward()
    return float(loss.detach()), {n: p.grad.clone() for n, p in policy.named_parameters() if p.grad is not None}


def test_gradient_checkpointing_gives_the_same_loss_and_gradients_and_recomputes():
    base = tiny_policy(freeze_vision=False)  # the vision tower trains too: its layers are checkpointed as well
    batch = tiny_batch(base.config)
    plain = prepare_policy(base, RuntimeSection(trainable="all"))
    ckpt = prepare_policy(base, RuntimeSection(trainable="all", gradient_checkpointing=True))
    assert ckpt.model.gradient_checkpointing and not plain.model.gradient_checkpointing
    calls = {"llm": 0, "vision": 0}
    ckpt.model.llm.layers[0].input_layernorm.register_forward_pre_hook(
        lambda *a: calls.__setitem__("llm", calls["llm"] + 1))
    ckpt.model.vision.encoder.layers[0].register_forward_pre_hook(
        lambda *a: calls.__setitem__("vision", calls["vision"] + 1))
    loss_a, grads_a = _loss_and_grads(plain, batch)
    loss_b, grads_b = _loss_and_grads(ckpt, batch)
    # forward: the velocity pass and the prefix pass; backward recomputes each: twice as many calls
    assert calls == {"llm": 4, "vision": 4}
    assert loss_a == pytest.approx(loss_b, rel=1e-6, abs=1e-7)
    assert set(grads_a) == set(grads_b) and len(grads_a) == len(list(base.parameters()))
    for n in grads_a:
        torch.testing.assert_close(grads_a[n], grads_b[n], rtol=1e-5, atol=1e-6, msg=n)
    # inference is untouched, and finalizing switches it off again
    with torch.no_grad():
        assert torch.equal(actions(plain, batch), actions(ckpt, batch))
    out = finalize_policy(ckpt, base, {})
    assert not out.model.gradient_checkpointing and not out.model.vision.encoder.gradient_checkpointing


# ------------------------------------------------------------------------------------------------ LoRA
def test_lora_trains_adapters_only_and_merges_into_base_shaped_weights():
    pytest.importorskip("peft")
    base = tiny_policy()
    batch = tiny_batch(base.config)
    rt = prepare_policy(base, RuntimeSection(lora={"rank": 4, "alpha": 8}), seed=1)
    ids = {id(p) for p in rt.editable_parameters()}
    names = [n for n, p in rt.named_parameters() if id(p) in ids]
    assert names and all(".lora_A." in n or ".lora_B." in n for n in names)
    assert {p.dtype for p in rt.editable_parameters()} == {torch.float32}
    assert torch.equal(actions(rt, batch), actions(base, batch))  # B starts at zero: the same policy
    edited = edit(rt, batch)
    unmerged = actions(edited, batch)
    out = finalize_policy(edited, base, {})
    assert_base_network(out, base)
    assert not any("lora" in k for k in out.state_dict())
    assert all(type(m).__module__.startswith(("torch.", "more_plugins.")) for m in out.modules())
    merged = actions(out, batch)
    torch.testing.assert_close(merged, unmerged, rtol=1e-4, atol=1e-4)  # merging is exact up to rounding
    assert (merged - actions(base, batch)).abs().max() > 1e-3  # and the edit changed the actions
    changed = changed_keys(out, base)
    # only the weights of adapted nn.Linear layers change: no bias, norm, embedding, nor the frozen vision tower
    linear = {f"{n}.weight" for n, m in base.named_modules() if isinstance(m, torch.nn.Linear)}
    assert changed and set(changed) <= linear
    assert not any(k.startswith("model.vision.") for k in changed)


def test_interpolating_a_lora_edit_scales_its_merged_weight_change_exactly():
    """edit.interpolate on a LoRA edit: only B moves toward the base's (zero), so the merged change of every adapted
    weight is the factor times the full edit's."""
    pytest.importorskip("peft")
    from more_framework.method.edit import interpolate_weights

    base = tiny_policy()
    batch = tiny_batch(base.config)
    rt = prepare_policy(base, RuntimeSection(lora={"rank": 4, "alpha": 8}), seed=1)
    edited = edit(rt, batch)
    half = copy.deepcopy(edited)
    interpolate_weights(half, rt, half.editable_parameters(), 0.5)
    full, mid = (finalize_policy(p, base, {}).state_dict() for p in (edited, half))
    b = base.state_dict()
    changed = [k for k in b if not torch.equal(full[k], b[k])]
    assert changed
    for k in changed:
        torch.testing.assert_close(mid[k] - b[k], 0.5 * (full[k] - b[k]), rtol=1e-4, atol=1e-6)


def test_lora_target_modules_choose_the_layers():
    pytest.importorskip("peft")
    base = tiny_policy()
    batch = tiny_batch(base.config)
    rt = prepare_policy(base, RuntimeSection(lora={"rank": 2, "target_modules": ["q_proj", "self_attn.v_proj"]}))
    changed = changed_keys(finalize_policy(edit(rt, batch), base, {}), base)
    assert changed and all(k.endswith(("q_proj.weight", "v_proj.weight")) for k in changed)
    assert any(k.startswith("model.expert.") for k in changed) and any(k.startswith("model.llm.") for k in changed)
    with pytest.raises(SpecError, match="runtime.lora.target_modules: 'qproj' matches no nn.Linear of the trainable "
                                        "parts; their names end in: .*q_proj"):
        prepare_policy(base, RuntimeSection(lora={"rank": 2, "target_modules": ["qproj"]}))


# ------------------------------------------------------------------------------------------------ trainable
@pytest.mark.parametrize("trainable, allowed, required", [
    ("action_expert", ("model.expert.", "model.action_in_proj.", "model.action_out_proj.", "model.time_mlp_"),
     ("model.expert.", "model.action_in_proj.")),
    (["projector", "llm"], ("model.projector.", "model.llm."), ("model.projector.", "model.llm.")),
])
def test_trainable_groups_restrict_what_an_edit_changes(trainable, allowed, required):
    base = tiny_policy()
    batch = tiny_batch(base.config)
    rt = prepare_policy(base, RuntimeSection(trainable=trainable))
    changed = changed_keys(finalize_policy(edit(rt, batch), base, {}), base)
    assert changed and all(k.startswith(allowed) for k in changed), changed
    assert all(any(k.startswith(r) for k in changed) for r in required), changed


class _NormPolicy(torch.nn.Module):
    """A linear layer and a BatchNorm, whose ``editable_parameters`` leave the BatchNorm out."""

    def __init__(self):
        super().__init__()
        self.lin = torch.nn.Linear(3, 4)
        self.norm = torch.nn.BatchNorm1d(4)

    def forward(self, x):
        return self.norm(self.lin(x))

    def editable_parameters(self):
        return list(self.lin.parameters())


@pytest.mark.parametrize("runtime", [RuntimeSection(dtype="bfloat16"), RuntimeSection(trainable="all")])
def test_a_runtime_edit_keeps_the_buffers_the_edit_changed(runtime):
    """The parameters an edit was not to train come back from the base; buffers (BatchNorm statistics) are the
    edited network's state, as with the default runtime, where the edit is the base policy's copy itself."""
    torch.manual_seed(0)
    base = _NormPolicy()
    rt = prepare_policy(base, runtime)
    assert rt is not base
    edited = copy.deepcopy(rt)
    with torch.no_grad():
        edited.norm.running_mean.add_(0.7)  # what a training-mode forward does to BatchNorm's statistics
        edited.norm.num_batches_tracked.add_(1)
        edited.norm.weight.add_(1.0)  # not among the trained parameters under "editable"
        edited.lin.weight.add_(0.5)
    out = finalize_policy(edited, base, {})
    assert not torch.allclose(out.norm.running_mean, base.norm.running_mean)
    assert out.norm.num_batches_tracked.item() == 1
    assert not torch.equal(out.lin.weight, base.lin.weight)
    if runtime.trainable == "editable":
        assert torch.equal(out.norm.weight, base.norm.weight)  # untrained parameter: the base's
    else:
        assert torch.equal(out.norm.weight, base.norm.weight + 1.0)


def test_trainable_all_includes_the_vision_tower_that_editable_leaves_out():
    base = tiny_policy()
    batch = tiny_batch(base.config)
    editable = changed_keys(finalize_policy(edit(prepare_policy(base, RuntimeSection(dtype="bfloat16")), batch),
                                            base, {}), base)
    everything = changed_keys(finalize_policy(edit(prepare_policy(base, RuntimeSection(trainable="all")), batch),
                                              base, {}), base)
    assert not any(k.startswith("model.vision.") for k in editable)
    assert any(k.startswith("model.vision.") for k in everything)


class _CameraEnv(gym.Env):
    """Observations like the knife handover's (two cameras, a state, an instruction), random."""

    def __init__(self):
        self.observation_space = gym.spaces.Dict({
            "image": gym.spaces.Box(0, 255, (16, 16, 3), np.uint8), "wrist_image": gym.spaces.Box(0, 255, (16, 16, 3),
                                                                                                  np.uint8),
            "state": gym.spaces.Box(-1, 1, (3,), np.float32)})
        self.action_space = gym.spaces.Box(-1, 1, (2,), np.float32)

    def reset(self, seed=None, options=None):
        super().reset(seed=seed)
        return self.observation_space.sample(), {"state": np.zeros(3)}


class _CameraTask(Task):
    name, modes, max_episode_steps = "cameras", ("a", "b"), 4

    def make_env(self, split="eval", render=False):
        return _CameraEnv()

    def make_expert(self, mode, rng):
        return lambda obs, info: np.zeros(2, np.float32)

    def geometry_mode(self, episode):
        return None


def test_the_runtime_check_warns_when_features_cannot_change_the_trained_parts():
    base = tiny_policy(image_keys=("image", "wrist_image"))
    task, features = _CameraTask(), VLAPrefixPool()
    expert_only = prepare_policy(base, RuntimeSection(trainable="action_expert"))
    (warning,) = check_runtime_policy(task, features, expert_only)
    assert "features of 'vla_prefix_pool' do not depend on the parameters runtime.trainable selects" in warning
    assert check_runtime_policy(task, features, prepare_policy(base, RuntimeSection(dtype="bfloat16"))) == []
    assert all(not p.requires_grad or p.grad is None for p in expert_only.parameters())


# ------------------------------------------------------------------------------------------------ π0.5 vs the task
def knife_checkpoint(d: Path, **cfg) -> Path:
    """A tiny π0.5 checkpoint in our layout; by default it fits the knife handover (two cameras, state 6, action 5)."""
    kw = dict(image_keys=("image", "wrist_image"), state_dim=6, action_dim=5, max_action_dim=8) | cfg
    Pi05Backbone().save(tiny_policy(**kw), d)
    return d


def test_a_pi05_checkpoint_that_fits_the_task_resolves(tmp_path):
    d = knife_checkpoint(tmp_path / "fits")
    r = resolve_spec(load_spec(KNIFE, [f"policy.checkpoint={d}"]))
    assert r.base_path == d


def test_a_pi05_checkpoint_that_does_not_fit_is_refused_with_one_line_per_mismatch(tmp_path):
    d = knife_checkpoint(tmp_path / "other_robot", image_keys=("front", "wrist_image"), state_dim=7, action_dim=3)
    with pytest.raises(SpecError) as e:
        resolve_spec(load_spec(KNIFE, [f"policy.checkpoint={d}"]))
    problems = e.value.problems
    assert len(problems) == 3 and all(p.startswith(f"policy.checkpoint: {d}: ") for p in problems)
    cam, state, action = problems
    assert "camera 'front' of the checkpoint (image_keys ['front', 'wrist_image']) is not a camera of the task " \
           "(its cameras: image, wrist_image)" in cam and "policy.options.overrides.image_keys" in cam
    assert "state_dim is 7 (from its config.json), the task's 'state' has 6 entries" in state
    assert "action_dim is 3 (from its config.json), the task's actions have 5 entries" in action
    # mapping the cameras fixes that line; a camera may be left out explicitly
    with pytest.raises(SpecError) as e:
        resolve_spec(load_spec(KNIFE, [f"policy.checkpoint={d}",
                                       "policy.options={overrides: {image_keys: [image, wrist_image]}}"]))
    assert len(e.value.problems) == 2
    with pytest.raises(SpecError) as e:
        resolve_spec(load_spec(KNIFE, [f"policy.checkpoint={d}", "policy.options={allow_missing_cameras: true}"]))
    assert not any("camera" in p for p in e.value.problems)


def test_tokenizer_and_state_key_mismatches_are_named(tmp_path):
    d = knife_checkpoint(tmp_path / "vocab")
    cfg = json.loads((d / "config.json").read_text())
    (d / "config.json").write_text(json.dumps(cfg | {"tokenizer_path": None, "state_key": "joints"}))
    shapes = {"image": (64, 64, 3), "wrist_image": (64, 64, 3), "state": (6,), "instruction": (128,)}
    problems = Pi05Backbone().check_against_task(d, shapes, 5)
    assert len(problems) == 2
    assert "has a 300-entry vocabulary but no tokenizer file was given" in problems[0]
    assert "state_key 'joints' of the checkpoint is missing in the task (its observations: image (64, 64, 3), " \
           "instruction (128,), state (6,), wrist_image (64, 64, 3)); set policy.options.overrides.state_key" \
           in problems[1]
    problems = Pi05Backbone(tokenizer_path=str(tmp_path / "nope.model"),
                            overrides={"state_key": "state"}).check_against_task(d, shapes, 5)
    assert problems == [f"{d}: tokenizer_path {tmp_path / 'nope.model'} is not a file (policy.options.tokenizer_path)"]


def test_missing_statistics_of_a_foreign_checkpoint_are_named(tmp_path):
    from test_pi05_loading import ARCH, lerobot_config, write_weights

    d = tmp_path / "lerobot"
    write_weights(d, tiny_policy(image_keys=("observation.images.base_0_rgb",), state_key="observation.state"),
                  lerobot=True)
    (d / "config.json").write_text(json.dumps(lerobot_config()))
    arch = {k: v for k, v in ARCH.items() if k not in {"image_size", "tokenizer_max_length"}}
    shapes = {"observation.images.base_0_rgb": (16, 16, 3), "observation.state": (3,)}
    problems = Pi05Backbone(overrides=arch).check_against_task(d, shapes, 2)
    assert problems and all(p.startswith(f"{d}: no ") and "statistics found" in p for p in problems)
    assert any("no action statistics found" in p and "policy.options.norm_stats" in p for p in problems)
    # with statistics in place, and the task's sizes, nothing is left
    from test_pi05_loading import all_stats, write_lerobot_stats

    write_lerobot_stats(d, all_stats(3, 0), all_stats(2, 1))
    assert Pi05Backbone(overrides=arch).check_against_task(d, shapes, 2) == []
    wrong = Pi05Backbone(overrides=arch).check_against_task(d, shapes | {"observation.state": (4,)}, 2)
    assert len(wrong) == 1 and "state_dim is 3 (from its statistics policy_preprocessor_step_3" in wrong[0]


def _validate(*overrides: str) -> tuple[int, str]:
    """``more spec validate specs/knife_handover.yaml --no-contract OVERRIDES``: exit code, output without any
    whitespace (the console wraps long lines)."""
    cmd = [sys.executable, "-m", "more_framework.cli", "spec", "validate", str(KNIFE), "--no-contract", *overrides]
    r = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT)
    assert "Traceback" not in r.stdout + r.stderr
    return r.returncode, "".join((r.stdout + r.stderr).split())


def _flat(text: str) -> str:
    return "".join(text.split())


def test_spec_validate_prints_the_mismatches_and_the_memory_estimate(tmp_path):
    bad = knife_checkpoint(tmp_path / "bad", state_dim=4)
    rc, out = _validate(f"policy.checkpoint={bad}")
    assert rc == 2
    assert _flat(f"policy.checkpoint: {bad}: state_dim is 4 (from its config.json), the task's 'state' has 6 "
                 "entries") in out
    good = knife_checkpoint(tmp_path / "good")
    rc, out = _validate(f"policy.checkpoint={good}", "runtime.dtype=bfloat16", "runtime.gradient_checkpointing=true")
    assert rc == 0, out
    assert _flat("for the edit on cpu in bfloat16 (fits): weights") in out
    assert _flat("(batch 64, gradient checkpointing;") in out  # MoRE's retain and redirect batches, 32 each


@pytest.mark.parametrize("row", [0, 3, 4, 5])
def test_the_pi05_memory_table_of_the_docs_is_what_spec_validate_prints(tmp_path, row):
    """docs/pi05.md's generated table (scripts/pi05_memory.py, a model on the meta device) and `more spec
    validate`'s memory line (the loaded policy, its runtime copy) give the same counts and bytes, at tiny scale."""
    sys.path.insert(0, str(ROOT / "scripts"))
    import pi05_memory

    from more_framework.inspect import estimate_edit_memory, gib, inspect_checkpoint
    from more_framework.runtime import memory_estimate

    label, overrides = pi05_memory.ROWS[row]
    if any(o.startswith("runtime.lora") for o in overrides):
        pytest.importorskip("peft")
    d = knife_checkpoint(tmp_path / "ckpt")
    spec = load_spec(KNIFE, [*overrides, f"policy.checkpoint={d}"])
    resolved = resolve_spec(spec)
    base = Pi05Backbone().load(d)
    runtime_base = prepare_policy(base, spec.runtime)
    line = memory_estimate(resolved, spec, runtime_base if runtime_base is not base else None)
    r = pi05_memory.memory_row(base.config, label, overrides, device="cpu")
    assert r.trained < r.parameters and r.memory.activations > 0
    rt = spec.runtime  # the same bytes, not only the same rounded GiB: `more inspect`'s summary, the runtime copy
    summary = inspect_checkpoint(d, device="cpu", dtype=rt.dtype, batch_size=r.batch,
                                 gradient_checkpointing=rt.gradient_checkpointing, backbone="pi05")
    if runtime_base is base:
        n, t = summary.parameters, summary.trainable_parameters
    else:
        n = sum(p.numel() for p in runtime_base.parameters())
        t = sum(p.numel() for p in runtime_base.editable_parameters())
    assert (r.parameters, r.trained) == (n, t)
    assert r.memory.to_dict() == estimate_edit_memory(n, t, dtype=rt.dtype, device="cpu",
                                                      activations=summary.memory.activations).to_dict()
    for part in (f"~{gib(r.memory.total)} for the edit on cpu in {spec.runtime.dtype}", f"weights {gib(r.memory.weights)}",
                 f"gradients {gib(r.memory.gradients)}", f"AdamW {gib(r.memory.optimizer)}",
                 f"activations ~{gib(r.memory.activations)} (batch {r.batch}",
                 f"{r.trained:,} of {r.parameters:,} parameters trained"):
        assert part in line, (part, line)


# ------------------------------------------------------------------------------------------------ the benchmark
def test_the_gpu_benchmark_runs_at_tiny_scale(tmp_path):
    sys.path.insert(0, str(ROOT / "benchmarks"))
    import bench_pi05_gpu

    assert bench_pi05_gpu.main(["--tiny", "--results-dir", str(tmp_path), "--name", "tiny"]) == 0
    before = (tmp_path / "tiny.json").read_text()
    assert bench_pi05_gpu.main(["--tiny", "--results-dir", str(tmp_path), "--name", "tiny"]) == 2  # refused first
    assert (tmp_path / "tiny.json").read_text() == before
    rec = json.loads((tmp_path / "tiny.json").read_text())
    assert rec["benchmark"] == "pi05_gpu_edit" and rec["tiny"] and rec["steps"] == 2
    assert rec["steps_per_s"] > 0 and rec["peak_rss_bytes"] > 0 and rec["same_network"]
    assert rec["runtime"]["gradient_checkpointing"] and rec["code"]["files"]
    import bench_render

    assert (tmp_path / "tiny.md").read_text() == bench_render.render(rec, "tiny")
    assert "**steps per second**" in (tmp_path / "tiny.md").read_text()


# ------------------------------------------------------------------------------------------------ the engine
@pytest.fixture(scope="module")
def dp_workspace(tmp_path_factory, train_tiny_base):
    """A tiny Diffusion Policy base for Push-T in a private zoo, and its demonstrations."""
    from more_framework.data.demos import generate_demos
    from more_framework.data.episodes import save_episodes
    from more_plugins.push_t.task import PushTTask

    ws = tmp_path_factory.mktemp("runtime")
    task = PushTTask()
    eps, _ = generate_demos(task, {"left": 4, "right": 4}, seed=3)
    save_episodes(eps, ws / "demos", task="push_t", modes=list(task.modes))
    train_tiny_base("push_t_dp_base", ws, f"dataset={ws / 'demos'}",
                    "backbone.config={down_dims: [16, 32], diffusion_step_embed_dim: 16, n_groups: 4}",
                    "training.steps=10", "training.warmup_steps=2", "training.checkpoint_every=10", "eval.seeds=1",
                    "task.options.max_episode_steps=8")
    return ws


@pytest.mark.parametrize("method, overrides", [
    ("more", ["runtime.dtype=bfloat16", "runtime.lora={rank: 4, alpha: 8}"]),
    ("cpl", ["method.name=cpl", "method.options={val_every: 2, pairs: 2, val_pairs: 4}", "edit.steps=2",
             "edit.lr=1e-3", "runtime.dtype=bfloat16", "runtime.trainable=all", "runtime.threads=1"]),
])
def test_a_bfloat16_edit_through_the_engine_publishes_the_base_network(dp_workspace, method, overrides):
    lora = any(o.startswith("runtime.lora") for o in overrides)
    if lora:
        pytest.importorskip("peft")
    from more_framework.engine import run_spec
    from more_framework.zoo.store import ZooStore
    from more_plugins.diffusion_policy.backbone import DiffusionPolicyBackbone

    ws = dp_workspace
    spec = load_spec(PUSH_T, [
        f"zoo={ws / 'zoo'}", TINY_BASE, f"data.dataset={ws / 'demos'}", "targets=[[left]]", "data.per_mode={left: 4, right: 4}",
        "classifier.max_epochs=2", "classifier.feature_draws=1", "edit.steps=4", "edit.val_every=2",
        "edit.gamma=1.0", "eval.seeds=2", "eval.latency_repeats=1", "eval.record_rerun=false",
        "task.options.max_episode_steps=8", *overrides, f"output_dir={ws / method}"])
    threads = torch.get_num_threads()
    rep = json.loads(run_spec(spec).report_json.read_text())
    assert rep["method"] == method and rep["spec"]["runtime"]["dtype"] == "bfloat16"
    # runtime.threads holds for the run (the report says so) and no longer
    assert rep["environment"]["torch_threads"] == (spec.runtime.threads or threads)
    assert torch.get_num_threads() == threads
    assert rep["latency"]["architecture"]["same_network"] is True
    assert rep["latency"]["flops"]["edited"] == rep["latency"]["flops"]["base"]
    store = ZooStore(ws / "zoo")
    edited, base = store.resolve(rep["targets"][0]["zoo_entry"]), store.resolve("push_t/dp-base@1")
    assert edited.provenance["spec"]["runtime"] == rep["spec"]["runtime"]
    he, _ = read_safetensors_header(edited.path / "model.safetensors")
    hb, _ = read_safetensors_header(base.path / "model.safetensors")
    # the checkpoint's own dtype (float32), its own tensors (LoRA's adapters merged, not added)
    assert {k: (v.dtype, v.shape) for k, v in he.items()} == {k: (v.dtype, v.shape) for k, v in hb.items()}
    assert {v.dtype for v in he.values()} == {"F32"}
    se, sb = load_file(str(edited.path / "model.safetensors")), load_file(str(base.path / "model.safetensors"))
    changed = [k for k in se if not torch.equal(se[k], sb[k])]
    dp = DiffusionPolicyBackbone().load(base.path)
    assert changed and not any("normalizer" in k for k in changed)  # statistics are the base's, bit for bit
    if lora:  # LoRA adapts nn.Linear layers only: the UNet's convolutions are the base's
        assert set(changed) <= {f"{n}.weight" for n, m in dp.named_modules() if isinstance(m, torch.nn.Linear)}
    else:
        assert any("conv" in k or "blocks" in k for k in changed)


def test_busy_cores_are_warned_about_only_when_threads_outnumber_the_free_ones():
    from more_framework.runtime import busy_cores_warning

    assert busy_cores_warning(2, 2, 0.3) is None          # an idle machine: both threads have a core
    assert busy_cores_warning(1, 2, 5.0) is None          # one thread never waits for another
    assert busy_cores_warning(4, 16, 8.0) is None         # enough free cores
    w = busy_cores_warning(2, 2, 1.2)                     # another job holds a core
    assert w and "load average 1.2 on 2 cores" in w and "runtime.threads" in w
