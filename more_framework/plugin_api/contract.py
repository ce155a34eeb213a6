"""The plugin contract, checked before any work: a tiny batch from the task's own environment goes through the
backbone's policy and the feature extractor exactly as the engine will use them, and every rule the engine relies
on is verified (shapes, dtypes, reductions, keywords, gradients, the save/load round trip).

A violation raises :class:`ContractError`: one short message naming the plugin, the method, what was expected
and what came back. ``more spec validate`` and every command that resolves a spec run these checks
(``check_contract``); docs/plugins.md states the same rules in prose.
"""

from __future__ import annotations

import inspect
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from .manager import PluginError

#: a round trip through save/load is skipped above this many parameters (a real-size VLA: minutes of disk I/O)
ROUND_TRIP_MAX_PARAMETERS = 50_000_000
BATCH = 2


class ContractError(PluginError):
    """A plugin breaks the contract of docs/plugins.md."""


@dataclass
class ContractReport:
    """What was checked, for ``more spec validate`` to print."""

    checks: list[str] = field(default_factory=list)
    skipped: list[str] = field(default_factory=list)


def _fail(plugin: str, method: str, expected: str, got: str) -> ContractError:
    return ContractError(f"{plugin}.{method}: expected {expected}, got {got} (see docs/plugins.md)")


def _shape(x) -> str:
    return f"{type(x).__name__} of shape {tuple(x.shape)} ({x.dtype})" if isinstance(x, torch.Tensor) \
        else f"{type(x).__name__}"


def task_batch(task, policy, split: str = "eval", seed: int = 0) -> dict:
    """A batch of ``BATCH`` windows built as the engine builds them, from real resets of the task's environment:
    the first observation repeated over the history (the engine's padding at an episode's start) and zero
    actions over the horizon."""
    env = task.make_env(split=split)
    try:
        frames = [env.reset(seed=seed + i)[0] for i in range(BATCH)]
        action_dim = int(np.prod(env.action_space.shape))
    finally:
        env.close()
    obs = {k: torch.as_tensor(np.stack([np.stack([f[k]] * policy.n_obs_steps) for f in frames]))
           for k in frames[0]}
    return {"obs": obs, "action": torch.zeros(BATCH, policy.horizon, action_dim),
            "mode": torch.zeros(BATCH, dtype=torch.long), "action_dim": action_dim}


def check_policy_attributes(policy, plugin: str, report: ContractReport) -> None:
    for attr in ("n_obs_steps", "horizon", "n_action_steps"):
        v = getattr(policy, attr, None)
        if not isinstance(v, int) or isinstance(v, bool) or v < 1:
            raise _fail(plugin, attr, "a positive int attribute of the policy", repr(v))
    if policy.n_action_steps > policy.horizon:
        raise _fail(plugin, "n_action_steps", f"<= horizon ({policy.horizon})", str(policy.n_action_steps))
    if not hasattr(getattr(policy, "config", None), "to_dict"):
        raise _fail(plugin, "config", "a config object with to_dict() (the full description of the policy)",
                    type(getattr(policy, "config", None)).__name__)
    report.checks.append(f"{plugin}: n_obs_steps {policy.n_obs_steps}, horizon {policy.horizon}, "
                         f"n_action_steps {policy.n_action_steps}, config")


def _editable(policy, plugin: str) -> list[torch.nn.Parameter]:
    fn = getattr(policy, "editable_parameters", None)
    if fn is None:
        raise _fail(plugin, "editable_parameters", "a method returning the parameters an edit may change",
                    "no such method")
    try:
        params = list(fn())
    except NotImplementedError:
        raise _fail(plugin, "editable_parameters", "an implementation", "NotImplementedError") from None
    if not params:
        raise _fail(plugin, "editable_parameters", "a non-empty list of parameters", "an empty list")
    own = {id(p) for p in policy.parameters()}
    if any(id(p) not in own for p in params):
        raise _fail(plugin, "editable_parameters", "parameters of the policy itself", "foreign tensors")
    return params


def check_groups(backbone, policy, plugin: str, report: ContractReport) -> None:
    """Every group the backbone declares (``Backbone.trainable_groups``) is a non-empty list of the policy's own
    parameters."""
    names = tuple(getattr(backbone, "trainable_groups", ()) or ())
    if not names:
        return
    own = {id(p) for p in policy.parameters()}
    if not hasattr(policy, "trainable_group"):
        raise _fail(plugin, "trainable_group", f"the parameters of the groups {list(names)} (Backbone."
                    "trainable_groups)", "no trainable_group method")
    empty = []
    for name in names:
        try:
            params = list(policy.trainable_group(name))
        except (KeyError, NotImplementedError):
            raise _fail(plugin, "trainable_group", f"the parameters of group {name!r} (Backbone.trainable_groups)",
                        "no such group") from None
        if any(id(p) not in own for p in params):
            raise _fail(plugin, "trainable_group", f"the policy's own parameters for {name!r}", "foreign tensors")
        if not params:  # a part this configuration lacks (a one-level UNet has no up path): naming it is refused
            empty.append(name)
    if len(empty) == len(names):
        raise _fail(plugin, "trainable_group", "parameters in at least one group", "every group empty")
    report.checks.append(f"{plugin}: parameter groups {', '.join(names)}"
                         + (f" ({', '.join(empty)} empty in this configuration)" if empty else ""))


def _takes_generator(fn) -> bool:
    try:
        sig = inspect.signature(fn)
    except (TypeError, ValueError):
        return True
    return "generator" in sig.parameters or any(p.kind is p.VAR_KEYWORD for p in sig.parameters.values())


def _grads_reach(value: torch.Tensor, params: list[torch.nn.Parameter]) -> bool:
    if not value.requires_grad:
        return False
    grads = torch.autograd.grad(value, params, allow_unused=True, retain_graph=False)
    return any(g is not None and bool(torch.any(g != 0)) for g in grads)


def check_actions(policy, batch: dict, plugin: str, report: ContractReport) -> None:
    if not _takes_generator(policy.predict_action_chunk):
        raise _fail(plugin, "predict_action_chunk", "a `generator` keyword (sampling noise)", "no such keyword")
    with torch.no_grad():
        a = policy.predict_action_chunk(batch["obs"], generator=torch.Generator().manual_seed(0))
    want = (BATCH, policy.n_action_steps, batch["action_dim"])
    if not isinstance(a, torch.Tensor) or tuple(a.shape) != want or not a.is_floating_point():
        raise _fail(plugin, "predict_action_chunk", f"a float tensor of shape {want} (B, n_action_steps, the "
                    "environment's action size)", _shape(a))
    if not torch.isfinite(a).all():
        raise _fail(plugin, "predict_action_chunk", "finite actions", "NaN or inf")
    report.checks.append(f"{plugin}: predict_action_chunk -> {tuple(a.shape)}")


def check_bc_loss(policy, batch: dict, params, plugin: str, report: ContractReport) -> None:
    if not _takes_generator(policy.bc_loss):
        raise _fail(plugin, "bc_loss", "a `generator` keyword", "no such keyword")
    policy.train()
    try:
        loss = policy.bc_loss(batch, generator=torch.Generator().manual_seed(0))
    finally:
        policy.eval()
    if not isinstance(loss, torch.Tensor) or tuple(loss.shape) != (BATCH,) or not loss.is_floating_point():
        raise _fail(plugin, "bc_loss", f"the per-sample loss, a float tensor of shape ({BATCH},) (B,): the "
                    "edit and CPL average or weight it themselves", _shape(loss))
    if not torch.isfinite(loss).all():
        raise _fail(plugin, "bc_loss", "finite values", "NaN or inf")
    if not _grads_reach(loss.sum(), params):
        raise _fail(plugin, "bc_loss", "a loss differentiable into editable_parameters()", "no gradient reaches them")
    report.checks.append(f"{plugin}: bc_loss -> ({BATCH},), gradients reach the editable parameters")


def check_frozen_inputs(policy, batch: dict, params, plugin: str, report: ContractReport) -> None:
    """``frozen_inputs`` (optional): entries with one row per sample, new keys, and the same loss with them as
    without, with the non-editable weights frozen as an edit freezes them."""
    if not hasattr(policy, "frozen_inputs"):  # a policy that does not subclass Policy, written before it existed
        report.checks.append(f"{plugin}: frozen_inputs -> none (not defined; nothing cached for edits)")
        return
    editable = {id(p) for p in params}
    flags = [(p, p.requires_grad) for p in policy.parameters()]
    for p in policy.parameters():
        p.requires_grad_(id(p) in editable)
    try:
        with torch.no_grad():
            extra = policy.frozen_inputs(batch["obs"])
        if not extra:
            report.checks.append(f"{plugin}: frozen_inputs -> none (nothing cached for edits)")
            return
        if not isinstance(extra, dict):
            raise _fail(plugin, "frozen_inputs", "a dict of observation entries", type(extra).__name__)
        clash = sorted(set(extra) & set(batch["obs"]))
        bad = {k: _shape(v) for k, v in extra.items() if not isinstance(v, torch.Tensor) or len(v) != BATCH}
        if clash or bad:
            raise _fail(plugin, "frozen_inputs", f"new entries with {BATCH} rows", f"existing keys {clash}" if clash
                        else f"{bad}")
        policy.train()
        try:  # the cached loss first: a plain pass that changed any state would otherwise hide a stale cache
            cached = policy.bc_loss({**batch, "obs": {**batch["obs"], **extra}},
                                    generator=torch.Generator().manual_seed(0)).detach()
            plain = policy.bc_loss(batch, generator=torch.Generator().manual_seed(0)).detach()
        finally:
            policy.eval()
        if not torch.allclose(cached, plain, rtol=1e-4, atol=1e-6):
            raise _fail(plugin, "frozen_inputs", "the same bc_loss with the cached entries as without",
                        f"a largest difference of {float((cached - plain).abs().max()):.3g}")
        report.checks.append(f"{plugin}: frozen_inputs -> {sorted(extra)}, the same loss with them")
    finally:
        for p, flag in flags:
            p.requires_grad_(flag)


def check_features(extractor, policy, batch: dict, params, plugin: str, report: ContractReport) -> int:
    name = f"feature extractor {extractor.name!r}"
    if not _takes_generator(extractor.features):
        raise _fail(name, "features", "a `generator` keyword (the noise and diffusion steps it draws)",
                    "no such keyword")
    f = extractor.features(policy, batch, generator=torch.Generator().manual_seed(0))
    if not isinstance(f, torch.Tensor) or f.dim() != 2 or f.shape[0] != BATCH or not f.is_floating_point():
        raise _fail(name, "features", f"a float tensor of shape ({BATCH}, F) (one flat feature vector per "
                    "sample: the classifier is an MLP over F)", _shape(f))
    if not torch.isfinite(f).all():
        raise _fail(name, "features", "finite values", "NaN or inf")
    if not _grads_reach(f.sum(), params):
        raise _fail(name, "features", f"features differentiable into {plugin}.editable_parameters() (the redirect "
                    "loss flows through them)", "no gradient reaches them")
    report.checks.append(f"{name}: features -> ({BATCH}, {f.shape[1]}), gradients reach the editable parameters")
    return int(f.shape[1])


def check_round_trip(backbone, policy, batch: dict, plugin: str, report: ContractReport) -> None:
    n = sum(p.numel() for p in policy.parameters())
    if n > ROUND_TRIP_MAX_PARAMETERS:
        report.skipped.append(f"{plugin}: save/load round trip ({n / 1e6:.0f} M parameters)")
        return
    with tempfile.TemporaryDirectory() as d:
        written = backbone.save(policy, Path(d))
        files = sorted(p.name for p in Path(d).iterdir())
        if not {"config.json", "model.safetensors"} <= set(files):
            raise _fail(f"backbone {backbone.name!r}", "save", "config.json and model.safetensors in the directory",
                        ", ".join(files) or "nothing")
        if written is not None and sorted(written) != files:
            raise _fail(f"backbone {backbone.name!r}", "save", f"the list of files written ({files})", str(written))
        loaded = backbone.load(Path(d))
    a, b = policy.state_dict(), loaded.state_dict()
    if list(a) != list(b) or any(not torch.equal(a[k].cpu(), b[k].cpu()) for k in a):
        raise _fail(f"backbone {backbone.name!r}", "load", "the state saved by save(), key for key", "other tensors")
    device = next(iter(a.values())).device if a else torch.device("cpu")
    if device.type != "cpu":  # compare the predictions on the device the policy runs on
        loaded.to(device)
    g = torch.Generator().manual_seed(0)
    with torch.no_grad():
        same = torch.equal(policy.predict_action_chunk(batch["obs"], generator=g),
                           loaded.predict_action_chunk(batch["obs"], generator=torch.Generator().manual_seed(0)))
    if not same:
        raise _fail(f"backbone {backbone.name!r}", "load", "a policy that predicts what the saved one predicts "
                    "for the same noise", "different actions")
    report.checks.append(f"backbone {backbone.name!r}: save/load round trip")


def windows_batch(windows, action_dim: int) -> dict:
    """The contract's tiny batch from recorded windows (a data-only task has no resets): the first ``BATCH``."""
    b = windows.batch(torch.arange(min(BATCH, len(windows))))
    return {"obs": b["obs"], "action": b["action"], "mode": b["mode"], "action_dim": int(action_dim)}


def check_contract(task, backbone, extractor, policy, split: str = "eval", batch: dict | None = None) -> ContractReport:
    """Every rule the engine relies on, on a tiny batch of real resets (or ``batch``: recorded windows, see
    :func:`windows_batch`). Raises ContractError on the first violation; the policy is left as it was (eval mode,
    no gradients kept)."""
    report = ContractReport()
    plugin = f"backbone {backbone.name!r} policy"
    check_policy_attributes(policy, plugin, report)
    params = _editable(policy, plugin)
    report.checks.append(f"{plugin}: {sum(p.numel() for p in params)} editable parameters")
    check_groups(backbone, policy, plugin, report)
    batch = batch if batch is not None else task_batch(task, policy, split=split)
    was_training = policy.training
    flags = [(p, p.requires_grad) for p in policy.parameters()]
    for p in params:  # as the edit does
        p.requires_grad_(True)
    try:
        policy.eval()
        check_actions(policy, batch, plugin, report)
        check_bc_loss(policy, batch, params, plugin, report)
        check_frozen_inputs(policy, batch, params, plugin, report)
        check_features(extractor, policy, batch, params, plugin, report)
    finally:
        for p, flag in flags:
            p.requires_grad_(flag)
            p.grad = None
        policy.train(was_training)
    check_round_trip(backbone, policy, batch, plugin, report)
    return report


def check_runtime_policy(task, extractor, policy, split: str = "eval", batch: dict | None = None) -> list[str]:
    """The policy an edit trains under the spec's ``runtime`` (device, dtype, LoRA, trainable parts;
    :mod:`more_framework.runtime`) on the contract's tiny batch: its ``bc_loss`` must be finite and reach what the
    edit trains (a :class:`ContractError` otherwise). Returns warnings: features that no gradient carries into
    those parameters (a feature-based term such as MoRE's redirect then cannot change them)."""
    where = "runtime"
    params = list(policy.editable_parameters())
    if not params:
        raise ContractError(f"{where}: runtime.trainable selects no parameter (see docs/spec.md, 'runtime')")
    batch = batch if batch is not None else task_batch(task, policy, split=split)
    flags = [(p, p.requires_grad) for p in policy.parameters()]
    for p in params:
        p.requires_grad_(True)
    warnings = []
    try:
        policy.train()
        loss = policy.bc_loss(batch, generator=torch.Generator().manual_seed(0))
        if not torch.isfinite(loss).all():
            raise ContractError(f"{where}: bc_loss is not finite under the runtime (dtype, LoRA); try "
                                "runtime.dtype=float32")
        if not _grads_reach(loss.sum(), params):
            raise ContractError(f"{where}: no gradient of bc_loss reaches the parameters runtime.trainable selects; "
                                "choose other groups")
        f = extractor.features(policy, batch, generator=torch.Generator().manual_seed(0))
        if not torch.isfinite(f).all():
            raise ContractError(f"{where}: the features of {extractor.name!r} are not finite under the runtime")
        if not _grads_reach(f.float().sum(), params):
            warnings.append(f"the features of {extractor.name!r} do not depend on the parameters runtime.trainable "
                            "selects: a feature-based term (MoRE's redirect) cannot change them; only bc_loss terms "
                            "train them")
    finally:
        for p, flag in flags:
            p.requires_grad_(flag)
            p.grad = None
        policy.eval()
    return warnings
