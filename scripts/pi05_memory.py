"""The memory table of docs/pi05.md ("Running on a GPU"): what `more spec validate` prints for an edit of the
released-size π0.5 under each runtime, computed from the code on the meta device (no weight is allocated).

Each row is the knife handover spec (specs/knife_handover.yaml: MoRE, its ``edit.batch_size``, two cameras as its
comment maps them) with runtime overrides, estimated with the functions `more spec validate` uses: the method's
batch hook, the parameters the runtime policy has and trains (:func:`more_framework.runtime.runtime_counts`, as the
contract check counts them; with the default runtime, :func:`more_plugins.pi05.inspect.parameter_groups` as
`more inspect` counts a checkpoint), :func:`more_plugins.pi05.inspect.activation_bytes` and
:func:`more_framework.inspect.estimate_edit_memory`. Besides the estimate, a run also holds the base as loaded
(float32), the runtime copy (when the runtime is not the default) and the best checkpoint of the fine-tune (one
state dict in the runtime dtype): "with the run's copies" adds them.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path

import torch

from more_framework.inspect import DTYPE_BYTES, MemoryEstimate, TensorInfo, estimate_edit_memory, gib
from more_framework.runtime import only_device, runtime_counts
from more_framework.spec.loader import load_spec
from more_plugins.pi05.config import BYTE_TOKENIZER, Pi05Config
from more_plugins.pi05.inspect import activation_bytes, parameter_groups
from more_plugins.pi05.policy import Pi05Policy

ROOT = Path(__file__).resolve().parent.parent
SPEC = ROOT / "specs" / "knife_handover.yaml"
#: the cameras the spec's comment maps the released checkpoint to (policy.options.overrides.image_keys)
CAMERAS = ("image", "wrist_image")
#: the GPU the prose speaks of
GPU_BYTES = 80 * 2 ** 30
#: (label, runtime overrides of the spec); ``{adapters}`` is the row's LoRA adapter count
ROWS = (
    ("float32, editable", []),
    ("float32, editable, gradient checkpointing", ["runtime.gradient_checkpointing=true"]),
    ("bfloat16, editable", ["runtime.dtype=bfloat16"]),
    ("bfloat16, editable, gradient checkpointing", ["runtime.dtype=bfloat16", "runtime.gradient_checkpointing=true"]),
    ("bfloat16, action_expert, gradient checkpointing",
     ["runtime.dtype=bfloat16", "runtime.gradient_checkpointing=true", "runtime.trainable=action_expert"]),
    ("bfloat16, LoRA rank 16 ({adapters} adapters), gradient checkpointing",
     ["runtime.dtype=bfloat16", "runtime.gradient_checkpointing=true", "runtime.lora={rank: 16}"]),
)
#: the row the prose sizes (bold in the table): the full model in bfloat16 with gradient checkpointing
SIZED = 3


def released_config(**overrides) -> Pi05Config:
    """The published π0.5 architecture (the config's defaults) with the spec's two cameras; the byte tokenizer, as
    the shapes do not depend on it."""
    return Pi05Config(**({"action_dim": 7, "state_dim": 8, "image_keys": CAMERAS, "tokenizer_path": BYTE_TOKENIZER}
                         | overrides))


@dataclass
class MemoryRow:
    label: str
    overrides: list[str]
    batch: int  # windows per step (the method's batch hook)
    parameters: int
    trained: int
    adapters: int
    memory: MemoryEstimate
    copies: int  # what the run holds besides the estimate

    @property
    def run_total(self) -> int:
        return self.memory.total + self.copies


def method_batch(spec) -> int:
    """The windows one step holds activations for, as `more spec validate` asks the method (32 if it says none)."""
    from more_framework.plugin_api.manager import default_registry

    method = default_registry().create("method", spec.method.name, spec.method.options)
    hook = getattr(method, "batch_size", None)
    batch = hook(spec) if callable(hook) else None
    return int(batch) if batch else 32


def memory_row(cfg: Pi05Config, label: str, overrides: list[str], *, device: str = "cuda", spec_path: Path = SPEC,
               policy: Pi05Policy | None = None) -> MemoryRow:
    """One row: the spec with ``overrides``, the π0.5 of ``cfg`` (built on the meta device unless given)."""
    spec = load_spec(spec_path, [*overrides, f"runtime.device={device}"])
    rt = spec.runtime
    if policy is None:
        with torch.device("meta"):
            policy = Pi05Policy(dataclasses.replace(cfg, tokenizer_path=BYTE_TOKENIZER))
    if only_device(rt):  # the base itself: `more inspect`'s counts, from the state dict's tensors
        tensors = {k: TensorInfo("F32", tuple(v.shape)) for k, v in policy.state_dict().items()
                   if not k.endswith(("_normalizer.offset", "_normalizer.scale"))}
        groups = parameter_groups(tensors)
        n = sum(groups.values())
        t, adapters = n - (groups["vision"] if cfg.freeze_vision else 0), 0
    else:
        n, t, adapters = runtime_counts(policy, rt)
    batch = method_batch(spec)
    mem = estimate_edit_memory(n, t, dtype=rt.dtype, device=device,
                               activations=activation_bytes(cfg, batch, rt.dtype, rt.gradient_checkpointing))
    b = DTYPE_BYTES[rt.dtype]
    base = n - adapters
    copies = base * 4 + (0 if only_device(rt) else base * b) + n * b
    return MemoryRow(label.format(adapters=_millions(adapters)), overrides, batch, n, t, adapters, mem, copies)


def memory_rows(cfg: Pi05Config | None = None) -> list[MemoryRow]:
    cfg = cfg or released_config()
    with torch.device("meta"):
        policy = Pi05Policy(cfg)
    return [memory_row(cfg, label, ov, policy=policy) for label, ov in ROWS]


def _millions(n: int) -> str:
    return f"{n / 1e6:,.0f} M" if n < 1e9 else f"{n / 1e9:.2f} B"


def memory_block() -> str:
    """The generated block of docs/pi05.md: the sentence that sizes the model, the table, what fits in 80 GiB."""
    cfg = released_config()
    rows = memory_rows(cfg)
    spec = load_spec(SPEC)
    prefix = len(cfg.image_keys) * cfg.num_patches + cfg.tokenizer_max_length
    lines = [f"By that estimate, the released π0.5 ({_millions(rows[0].parameters)} parameters; {len(cfg.image_keys)} "
             f"cameras, {prefix} prefix tokens) edited as specs/knife_handover.yaml does (method "
             f"`{spec.method.name}`, `edit.batch_size: {spec.edit.batch_size}`, {rows[0].batch} windows per step) "
             "needs:", "",
             "| runtime | trained | weights | gradients + AdamW | activations | estimate | with the run's copies |",
             "|---|---|---|---|---|---|---|"]
    for i, r in enumerate(rows):
        m, bold = r.memory, "**" if i == SIZED else ""
        lines.append(f"| {bold}{r.label}{bold} | {_millions(r.trained)} | {gib(m.weights)} | "
                     f"{gib(m.gradients + m.optimizer)} | {gib(m.activations)} | {bold}{gib(m.total)}{bold} | "
                     f"{gib(r.run_total)} |")
    sized, gpu = rows[SIZED], f"{GPU_BYTES / 2 ** 30:g} GiB"
    fit = [r.label for r in rows if r.run_total <= GPU_BYTES]
    plain = [r for r in rows if "gradient_checkpointing=true" not in " ".join(r.overrides)]
    text = (f"Besides what the estimate counts (the weights the method trains), an edit run holds the base as loaded "
            f"(float32, {gib((sized.parameters - sized.adapters) * 4)}) for evaluation, the runtime copy the method "
            f"copies from, and the best checkpoint of the fine-tune (one state dict in `dtype`): {gib(sized.copies)} "
            f"more for {sized.label}, {gib(sized.run_total)} in all (the last column). On a GPU with {gpu}, "
            + (f"these fit at this batch: {'; '.join(fit)}." if fit else "none of these fits at this batch."))
    if plain and all(r.memory.activations > GPU_BYTES for r in plain):
        text += " Without gradient checkpointing the activations alone exceed it."
    return "\n".join(lines + ["", text])
