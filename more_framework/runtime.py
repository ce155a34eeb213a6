"""Where and how an edit runs: the spec's ``runtime`` section (device, dtype, gradient checkpointing, the
parameters an edit may change, LoRA), backbone-agnostic.

The engine moves the base policy to ``runtime.device`` (it is evaluated there, as the backbone loaded it) and
gives the edit methods a *runtime policy* (:func:`prepare_policy`): a copy with its weights in
``runtime.dtype``, gradient checkpointing on, LoRA adapters on the ``nn.Linear`` layers of the trainable parts
(through ``peft``, adapters in float32), and ``editable_parameters()`` answering what ``runtime.trainable`` names
(the adapters alone under LoRA). Methods need nothing new: they deep-copy ``ctx.base`` and train its
``editable_parameters()`` as before. Normalisation statistics and other buffers stay in the dtype they were
loaded in.

What a method returns is turned back into the base's network by :func:`finalize_policy`: adapters merged into
the weights they adapt (``W + (alpha / r) B A``, added to the base's own weights in float32) and removed, every
parameter the edit did not train taken from the base as loaded (buffers, e.g. BatchNorm statistics, as the edit left
them), a tensor trained in another dtype taken as the base's
own plus the change the edit made to it (so no precision is lost to the runtime dtype where the edit changed
nothing), every tensor in the dtype the policy was loaded with, its value rounded through the checkpoint's own dtype
(:meth:`Backbone.checkpoint_dtypes`), so that what is evaluated is exactly what is published, and
:func:`saved_dtypes` saves it in that dtype. The result has the base's modules, state-dict keys, shapes and
dtypes: the zero-inference-cost claim holds for LoRA edits too.

With the defaults (``cpu``, ``float32``, ``editable``, no checkpointing, no LoRA; any ``threads``) the runtime
policy is the base policy itself and nothing here runs: the edit is what it always was.
"""

from __future__ import annotations

import contextlib
import copy
import importlib.util
import re
import types
from dataclasses import dataclass

import torch
from torch import nn

from .spec.loader import SpecError
from .spec.schema import TRAINABLE_BUILTIN, RuntimeSection

#: ``runtime.dtype`` -> torch dtype
TORCH_DTYPES = {"float32": torch.float32, "bfloat16": torch.bfloat16, "float16": torch.float16}
#: safetensors dtype names of floating tensors -> torch dtype
SAFETENSORS_DTYPES = {"F64": torch.float64, "F32": torch.float32, "BF16": torch.bfloat16, "F16": torch.float16}
#: the attribute a runtime policy keeps its :class:`RuntimeState` in (copied with the policy by ``deepcopy``)
STATE_ATTR = "_more_runtime"
#: the peft adapter name
ADAPTER = "default"


@dataclass(frozen=True)
class RuntimeState:
    """What a runtime policy is: the parameter names ``editable_parameters()`` returns, the state-dict names whose
    edited values are kept (``None``: all of them), the ``nn.Linear`` modules carrying LoRA adapters, and whether
    gradient checkpointing is on."""

    editable: tuple[str, ...]
    kept: frozenset[str] | None
    adapters: tuple[str, ...] = ()
    checkpointing: bool = False


# ------------------------------------------------------------------------------------------------ checks
def cuda_count() -> int:
    try:
        return torch.cuda.device_count() if torch.cuda.is_available() else 0
    except (RuntimeError, AssertionError):
        return 0


def resolve_device(device: str) -> torch.device:
    """``auto`` is ``cuda`` where torch finds a GPU, else ``cpu``; the others are themselves."""
    if device == "auto":
        return torch.device("cuda" if cuda_count() else "cpu")
    return torch.device(device)


def device_problems(field: str, device: str) -> list[str]:
    """What makes ``device`` (the value of spec field ``field``) impossible here: a CUDA device on a machine without
    one, or an index past the GPUs torch sees (one message per problem, naming the field)."""
    if not device.startswith("cuda"):
        return []
    n = cuda_count()
    index = int(device.split(":")[1]) if ":" in device else 0
    if n == 0:
        why = "a CPU build" if torch.version.cuda is None else "no GPU is visible"
        return [f"{field}: {device!r} asked for, but torch {torch.__version__} finds no CUDA device here ({why}); "
                f"use {field}=cpu, or auto (cuda where there is one)"]
    if index >= n:
        return [f"{field}: {device!r} asked for, but torch finds {n} CUDA device(s) (cuda:0 ... cuda:{n - 1})"]
    return []


def only_device(runtime: RuntimeSection) -> bool:
    """The runtime changes nothing but the device (and torch's CPU threads, which change no weight): the base
    policy itself is what methods edit."""
    return runtime.model_copy(update={"device": "cpu", "threads": None}) == RuntimeSection()


def runtime_problems(runtime: RuntimeSection, backbone) -> list[str]:
    """What makes ``runtime`` impossible here, found before anything is loaded (one message per problem, with the
    field): a CUDA device on a machine without one, a group the backbone does not have, gradient checkpointing a
    backbone does not support, LoRA without peft."""
    problems = device_problems("runtime.device", runtime.device)
    allowed = (*TRAINABLE_BUILTIN, *getattr(backbone, "trainable_groups", ()))
    bad = [g for g in runtime.trainable_groups if g not in allowed]
    if bad:
        problems.append(f"runtime.trainable: backbone {backbone.name!r} has no parameter group {bad[0]!r}; "
                        f"allowed: {', '.join(allowed)}")
    if runtime.gradient_checkpointing and not getattr(backbone, "supports_gradient_checkpointing", False):
        problems.append(f"runtime.gradient_checkpointing: backbone {backbone.name!r} does not support it; set it to "
                        "false")
    if runtime.dtype == "float16" and runtime.lora is None:
        problems.append("runtime.dtype: float16 would train the weights themselves in half precision, where AdamW's "
                        "epsilon (1e-8) is 0 and small updates underflow; use bfloat16, or float16 with runtime.lora "
                        "(the adapters train in float32)")
    if runtime.lora is not None and importlib.util.find_spec("peft") is None:
        problems.append("runtime.lora: needs the peft package: pip install 'more-framework[lora]' (or pip install "
                        "peft)")
    return problems


# ------------------------------------------------------------------------------------------------ the policy
def trainable_names(policy: nn.Module, runtime: RuntimeSection, source: str = "<spec>") -> list[str]:
    """The names of the parameters ``runtime.trainable`` selects (the union of its groups, in module order)."""
    names = {id(p): n for n, p in policy.named_parameters()}
    chosen: set[str] = set()
    for group in runtime.trainable_groups:
        if group == "all":
            params = list(policy.parameters())
        elif group == "editable":
            params = list(policy.editable_parameters())
        else:
            try:
                params = list(policy.trainable_group(group))
            except (KeyError, NotImplementedError):
                raise SpecError(source, [f"runtime.trainable: the policy ({type(policy).__name__}) gives no parameter "
                                         f"group {group!r}"]) from None
        if not params or any(id(p) not in names for p in params):
            raise SpecError(source, [f"runtime.trainable: group {group!r} of {type(policy).__name__} is "
                                     + ("empty" if not params else "not made of the policy's own parameters")])
        chosen |= {names[id(p)] for p in params}
    return [n for n in names.values() if n in chosen]


def lora_targets(policy: nn.Module, trainable: list[str], lora, source: str = "<spec>") -> list[str]:
    """The ``nn.Linear`` modules LoRA adapts: those whose weight is trainable and whose name matches
    ``lora.target_modules`` (a name or a dotted suffix of it, as peft matches; every one when not given)."""
    trainable_set = set(trainable)
    linear = [n for n, m in policy.named_modules() if isinstance(m, nn.Linear) and f"{n}.weight" in trainable_set]
    if lora.target_modules is None:
        targets = linear
    else:
        def hit(name: str, key: str) -> bool:
            return name == key or name.endswith("." + key)

        unmatched = [k for k in lora.target_modules if not any(hit(n, k) for n in linear)]
        if unmatched:
            kinds = sorted({n.rsplit(".", 1)[-1] for n in linear})
            raise SpecError(source, [f"runtime.lora.target_modules: {unmatched[0]!r} matches no nn.Linear of the "
                                     f"trainable parts; their names end in: {', '.join(kinds[:20]) or 'none'}"])
        targets = [n for n in linear if any(hit(n, k) for k in lora.target_modules)]
    if not targets:
        raise SpecError(source, ["runtime.lora: the trainable parts have no nn.Linear layer to adapt"])
    return targets


def inject_lora(policy: nn.Module, targets: list[str], lora, seed: int) -> list[str]:
    """Add peft LoRA adapters (``B`` zero, so the policy's outputs are unchanged; ``A`` drawn from ``seed``
    without touching the global random state) to ``targets``, in float32; returns the adapter parameter names."""
    from peft import LoraConfig, inject_adapter_in_model

    pattern = "^(?:" + "|".join(re.escape(t) for t in targets) + ")$"
    config = LoraConfig(r=lora.rank, lora_alpha=lora.alpha if lora.alpha is not None else lora.rank,
                        target_modules=pattern, lora_dropout=lora.dropout, bias="none")
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        inject_adapter_in_model(config, policy, adapter_name=ADAPTER)
    for name in targets:
        layer = policy.get_submodule(name)
        layer.lora_A[ADAPTER].float()
        layer.lora_B[ADAPTER].float()
    return [n for n, _ in policy.named_parameters()
            if any(n.startswith(f"{t}.lora_A.") or n.startswith(f"{t}.lora_B.") for t in targets)]


def runtime_counts(policy: nn.Module, runtime: RuntimeSection, source: str = "<spec>") -> tuple[int, int, int]:
    """``(parameters, trained, adapters)`` of the runtime policy :func:`prepare_policy` would make of ``policy``,
    counted without making it (``policy`` may live on the meta device; LoRA needs no peft here): all its parameters
    (the adapters included), those its ``editable_parameters()`` returns, and the LoRA adapter parameters (``r``
    times ``in + out`` features per adapted ``nn.Linear``, peft's ``A`` and ``B``). With the defaults (the base
    policy itself), the policy's own ``editable_parameters()``."""
    total = sum(p.numel() for p in policy.parameters())
    if only_device(runtime):
        return total, sum(p.numel() for p in policy.editable_parameters()), 0
    sizes = dict((n, p.numel()) for n, p in policy.named_parameters())
    names = trainable_names(policy, runtime, source)
    if runtime.lora is None:
        return total, sum(sizes[n] for n in names), 0
    layers = [policy.get_submodule(t) for t in lora_targets(policy, names, runtime.lora, source)]
    adapters = sum(runtime.lora.rank * (m.in_features + m.out_features) for m in layers)
    return total + adapters, adapters, adapters


def _runtime_editable(self) -> list[nn.Parameter]:
    """``editable_parameters()`` of a runtime policy: what ``runtime.trainable`` (or LoRA) selected."""
    wanted = set(self.__dict__[STATE_ATTR].editable)
    return [p for n, p in self.named_parameters() if n in wanted]


def prepare_policy(base: nn.Module, runtime: RuntimeSection, *, seed: int = 0, source: str = "<spec>") -> nn.Module:
    """The policy the edit methods get (``ctx.base``): ``base`` itself when the runtime changes at most the device,
    else a copy in ``runtime.dtype`` with gradient checkpointing, LoRA and ``editable_parameters()`` as the
    runtime says (module docstring). ``base`` is already on the runtime's device."""
    if only_device(runtime):
        return base
    policy = copy.deepcopy(base)
    names = trainable_names(policy, runtime, source)
    dtype = TORCH_DTYPES[runtime.dtype]
    with torch.no_grad():
        for p in policy.parameters():
            if p.is_floating_point() and p.dtype != dtype:
                p.data = p.data.to(dtype)
    if runtime.gradient_checkpointing:
        policy.set_gradient_checkpointing(True)
    adapters: list[str] = []
    kept: frozenset[str] | None = frozenset(names)
    if runtime.lora is not None:
        adapters = lora_targets(policy, names, runtime.lora, source)
        names = inject_lora(policy, adapters, runtime.lora, seed)
        kept = frozenset()  # only the merged adapters change the weights
    policy.__dict__[STATE_ATTR] = RuntimeState(tuple(names), kept, tuple(adapters), runtime.gradient_checkpointing)
    policy.__dict__["editable_parameters"] = types.MethodType(_runtime_editable, policy)
    return policy


def runtime_state(policy: nn.Module) -> RuntimeState | None:
    return policy.__dict__.get(STATE_ATTR)


def torch_dtypes(names: dict[str, str]) -> dict[str, torch.dtype]:
    """Safetensors dtype names -> torch dtypes, floating tensors only."""
    return {k: SAFETENSORS_DTYPES[v] for k, v in names.items() if v in SAFETENSORS_DTYPES}


def needs_finalize(runtime: RuntimeSection, base: nn.Module, file_dtypes: dict[str, torch.dtype]) -> bool:
    """Whether edited policies must be finalized: the runtime is not the default, or the checkpoint's dtypes are
    not those the policy was loaded in (a bfloat16 file loaded as float32)."""
    if not only_device(runtime):
        return True
    return any(t.is_floating_point() and file_dtypes.get(k, t.dtype) != t.dtype for k, t in base.state_dict().items())


def finalize_policy(edited: nn.Module, base: nn.Module, file_dtypes: dict[str, torch.dtype]) -> nn.Module:
    """The base's network with the edit's weights (module docstring): adapters merged and removed, what was not
    trained taken from ``base`` (shared with it, not copied), every tensor in ``base``'s dtype with its value
    rounded through the checkpoint's dtype. In place; returns ``edited``."""
    state = edited.__dict__.pop(STATE_ATTR, None)
    method = edited.__dict__.get("editable_parameters")
    if isinstance(method, types.MethodType) and method.__func__ is _runtime_editable:
        del edited.__dict__["editable_parameters"]
    deltas: dict[str, torch.Tensor] = {}
    if state is not None:
        if state.checkpointing:
            edited.set_gradient_checkpointing(False)
        for name in state.adapters:
            layer = edited.get_submodule(name)
            with torch.no_grad():
                deltas[f"{name}.weight"] = layer.get_delta_weight(ADAPTER).detach().float()
            parent, _, child = name.rpartition(".")
            setattr(edited.get_submodule(parent) if parent else edited, child, layer.get_base_layer())
    reference = base.state_dict()
    param_names = {n for n, _ in edited.named_parameters()}
    with torch.no_grad():
        for k, t in edited.state_dict(keep_vars=True).items():
            ref = reference.get(k)
            if ref is None or not t.is_floating_point() or not ref.is_floating_point():
                continue
            if k in deltas:
                v = ref.float() + deltas[k].to(ref.device)
            elif state is not None and state.kept is not None and k not in state.kept and k in param_names:
                v = ref  # a parameter the edit was not to train (buffers, e.g. BatchNorm statistics, keep the edit's)
            elif t.dtype != ref.dtype:  # trained in another dtype: its change, added to the base's own tensor
                change = t.detach().float() - ref.to(t.dtype).float()
                v = ref if not change.any() else ref.float() + change
            else:
                v = t.detach()
            v = v.to(device=ref.device, dtype=file_dtypes.get(k, ref.dtype)).to(ref.dtype)
            t.data = v
    return edited


@contextlib.contextmanager
def saved_dtypes(policy: nn.Module, file_dtypes: dict[str, torch.dtype]):
    """``policy`` with every tensor in the checkpoint's dtype while the block runs (to save it), then as it was."""
    changed = []
    with torch.no_grad():
        for k, t in policy.state_dict(keep_vars=True).items():
            d = file_dtypes.get(k)
            if d is not None and t.is_floating_point() and t.dtype != d:
                changed.append((t, t.data))
                t.data = t.data.to(d)
    try:
        yield policy
    finally:
        for t, old in changed:
            t.data = old


# ------------------------------------------------------------------------------------------------ memory
def memory_estimate(resolved, spec, runtime_policy: nn.Module | None = None) -> str:
    """One line: the memory the edit needs on the runtime's device in its dtype, as ``more inspect`` estimates it
    (weights, gradients and AdamW states of the trained parameters, the backbone's activation estimate for the
    method's batch), with the trained parameters counted from ``runtime_policy`` when it is given (what
    ``runtime.trainable`` and LoRA select)."""
    from .inspect import InspectError, estimate_edit_memory, gib, inspect_checkpoint

    rt = spec.runtime
    device = str(resolve_device(rt.device))
    batch = None
    hook = getattr(resolved.method, "batch_size", None)
    if callable(hook):
        try:
            batch = hook(spec)
        except Exception:  # a method's estimate hook must not stop validation
            batch = None
    b = int(batch) if batch else 32
    try:
        summary = inspect_checkpoint(resolved.base_path, device=device, dtype=rt.dtype, batch_size=b,
                                     gradient_checkpointing=rt.gradient_checkpointing, backbone=resolved.backbone.name,
                                     options=spec.policy.options)
    except (InspectError, OSError, ValueError) as e:
        return f"memory: not estimated ({e})"
    mem, n, t = summary.memory, summary.parameters, summary.trainable_parameters
    note = ""
    if runtime_policy is not None and runtime_state(runtime_policy) is not None:
        n = sum(p.numel() for p in runtime_policy.parameters())
        t = sum(p.numel() for p in runtime_policy.editable_parameters())
        mem = estimate_edit_memory(n, t, dtype=rt.dtype, device=device, activations=mem.activations)
    elif rt.lora is not None or rt.trainable_groups != ("editable",):
        note = "; counts every editable parameter as trained (runtime.trainable / lora train fewer; the contract " \
               "check counts them)"
    fits = {None: "", True: " (fits)", False: " (does NOT fit)"}[mem.fits]
    batch_note = f"batch {b}" + ("" if batch else " (the method does not say its batch)")
    return (f"memory: ~{gib(mem.total)} for the edit on {device} in {rt.dtype}{fits}: weights {gib(mem.weights)} + "
            f"gradients {gib(mem.gradients)} + AdamW {gib(mem.optimizer)} + activations ~{gib(mem.activations)} "
            f"({batch_note}{', gradient checkpointing' if rt.gradient_checkpointing else ''}; {t:,} of {n:,} "
            f"parameters trained{note})" + (f"; the device has {gib(mem.capacity)}" if mem.capacity else ""))


def busy_cores_warning(threads: int, cpus: int, load: float) -> str | None:
    """A warning when torch's ``threads`` cannot all have a core: the 1-minute ``load`` average leaves fewer than
    ``threads`` of the ``cpus`` free. Threads that outnumber the free cores wait on each other at every operation
    (an edit can run many times slower than on one thread); None when they fit or run alone."""
    if threads <= 1:
        return None
    free = cpus - load
    if free >= threads - 0.5:
        return None
    return (f"the machine is busy (load average {load:.1f} on {cpus} cores) and torch runs {threads} threads: "
            "threads that outnumber the free cores wait on each other and can be many times slower than one; set "
            "runtime.threads (for example runtime.threads=1) or run on an idle machine")
