"""Describe a checkpoint directory without loading its weights (the ``more inspect DIR`` command).

Nothing here allocates a tensor: shapes and dtypes come from the safetensors header (the 8-byte length and
the JSON that open every ``.safetensors`` file), configuration from the JSON files beside it. A backbone
plugin that knows more about its checkpoints (foreign layouts, statistics, tokenizers, activations) provides
``inspect(directory, *, device, dtype, batch_size, gradient_checkpointing)`` on its :class:`Backbone` and
returns a :class:`CheckpointSummary`; for the others a generic summary is made from the header alone.

The command is a few lines::

    summary = inspect_checkpoint(directory, device="cuda", dtype="bfloat16", options=spec_backbone_options)
    console.print(summary.format(), markup=False, highlight=False)

Memory an edit needs (:func:`estimate_edit_memory`), in bytes, with ``b`` the bytes of one element of the
training dtype, ``N`` all parameters and ``T`` the trainable ones:
``weights N·b + gradients T·b + AdamW 2·T·b (exp_avg and exp_avg_sq, kept in the parameters' dtype) +
activations`` (the backbone's rough estimate for one training batch; 0 when it gives none).
"""

from __future__ import annotations

import json
import os
import struct
from dataclasses import asdict, dataclass, field
from pathlib import Path

#: bytes per element of the safetensors dtypes
SAFETENSORS_DTYPE_BYTES = {"F64": 8, "F32": 4, "F16": 2, "BF16": 2, "I64": 8, "I32": 4, "I16": 2, "I8": 1, "U8": 1,
                           "BOOL": 1, "F8_E4M3": 1, "F8_E5M2": 1, "U16": 2, "U32": 4, "U64": 8}
#: bytes per element of the training dtypes an edit can run in
DTYPE_BYTES = {"float32": 4, "float16": 2, "bfloat16": 2, "float64": 8}
#: the largest header read (safetensors caps headers at 100 MB)
MAX_HEADER_BYTES = 100_000_000


class InspectError(ValueError):
    """A directory that cannot be described; the message says what is missing."""


# ------------------------------------------------------------------------------------------------ headers
@dataclass(frozen=True)
class TensorInfo:
    """One tensor as a safetensors header describes it (no data read)."""

    dtype: str
    shape: tuple[int, ...]

    @property
    def numel(self) -> int:
        n = 1
        for s in self.shape:
            n *= int(s)
        return n

    @property
    def nbytes(self) -> int:
        return self.numel * SAFETENSORS_DTYPE_BYTES.get(self.dtype, 4)


def read_safetensors_header(path: str | Path) -> tuple[dict[str, TensorInfo], dict[str, str]]:
    """``({name: TensorInfo}, metadata)`` of one ``.safetensors`` file, from its header only: works on files
    whose tensors would not fit in memory, and on header-only files (the data need not be there)."""
    path = Path(path)
    with path.open("rb") as f:
        raw = f.read(8)
        if len(raw) != 8:
            raise InspectError(f"{path} is not a safetensors file (shorter than its 8-byte header length)")
        (n,) = struct.unpack("<Q", raw)
        if n > MAX_HEADER_BYTES:
            raise InspectError(f"{path} is not a safetensors file (header length {n})")
        try:
            header = json.loads(f.read(n))
        except (json.JSONDecodeError, UnicodeDecodeError) as e:
            raise InspectError(f"{path} is not a safetensors file (unreadable header: {e})") from e
    meta = header.pop("__metadata__", None) or {}
    return {k: TensorInfo(str(v["dtype"]), tuple(int(s) for s in v["shape"])) for k, v in header.items()}, meta


def read_weights_header(directory: str | Path) -> tuple[dict[str, TensorInfo], dict[str, str], list[Path]]:
    """The tensors of a checkpoint directory: ``model.safetensors``, or the shards a
    ``model.safetensors.index.json`` lists. Returns ``(tensors, metadata, files)``."""
    directory = Path(directory)
    single, index = directory / "model.safetensors", directory / "model.safetensors.index.json"
    if single.is_file():
        tensors, meta = read_safetensors_header(single)
        return tensors, meta, [single]
    if index.is_file():
        shards = sorted(set(json.loads(index.read_text()).get("weight_map", {}).values()))
        tensors, meta = {}, {}
        for shard in shards:
            t, m = read_safetensors_header(directory / shard)
            tensors.update(t)
            meta.update(m)
        return tensors, meta, [directory / s for s in shards]
    raise InspectError(f"{directory} has no model.safetensors (nor model.safetensors.index.json)")


def read_json(path: Path) -> dict:
    """A JSON object file, ``{}`` when absent."""
    return json.loads(path.read_text()) if path.is_file() else {}


# ------------------------------------------------------------------------------------------------ memory
def device_capacity(device: str) -> int | None:
    """Total memory of ``device`` in bytes, when it can be known here (``None`` otherwise)."""
    dev = str(device)
    if dev.startswith("cuda"):
        try:
            import torch

            if torch.cuda.is_available():
                index = int(dev.split(":")[1]) if ":" in dev else 0
                return int(torch.cuda.get_device_properties(index).total_memory)
        except (ImportError, RuntimeError, ValueError, AssertionError):
            return None
        return None
    if dev == "cpu":
        try:
            return int(os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES"))
        except (ValueError, OSError, AttributeError):
            return None
    return None


@dataclass
class MemoryEstimate:
    """The memory an edit needs, in bytes, piece by piece (formula in :func:`estimate_edit_memory`)."""

    device: str
    dtype: str
    weights: int
    gradients: int
    optimizer: int
    activations: int
    capacity: int | None = None
    formula: str = ""

    @property
    def total(self) -> int:
        return self.weights + self.gradients + self.optimizer + self.activations

    @property
    def fits(self) -> bool | None:
        """Whether the total is below the device's memory (``None`` when that is unknown)."""
        return None if self.capacity is None else self.total <= self.capacity

    def to_dict(self) -> dict:
        return {**asdict(self), "total": self.total, "fits": self.fits}


def estimate_edit_memory(n_params: int, n_trainable: int, *, dtype: str = "float32", device: str = "cuda",
                         activations: int = 0) -> MemoryEstimate:
    """Weights ``N·b`` + gradients ``T·b`` + AdamW states ``2·T·b`` + ``activations`` (``b`` bytes per element
    of ``dtype``; torch's AdamW keeps both moments in the parameters' dtype; no fp32 master copy counted)."""
    if dtype not in DTYPE_BYTES:
        raise InspectError(f"unknown dtype {dtype!r} (known: {sorted(DTYPE_BYTES)})")
    b = DTYPE_BYTES[dtype]
    return MemoryEstimate(
        device=str(device), dtype=dtype, weights=n_params * b, gradients=n_trainable * b,
        optimizer=2 * n_trainable * b, activations=int(activations), capacity=device_capacity(device),
        formula=f"weights N*{b} + gradients T*{b} + AdamW 2*T*{b} + activations (N={n_params:,}, T={n_trainable:,})")


# ------------------------------------------------------------------------------------------------ summary
def gib(n: int | None) -> str:
    return "?" if n is None else f"{n / 2 ** 30:.2f} GiB"


@dataclass
class CheckpointSummary:
    """What ``more inspect`` prints: layout, sizes, statistics, tokenizer, parameters, memory, notices."""

    directory: str
    backbone: str
    layout: str
    parameters: int
    trainable_parameters: int
    memory: MemoryEstimate
    state_dim: int | None = None
    action_dim: int | None = None
    #: ``{"state"|"action": "where (mode)" or "missing: ..."}``
    stats: dict[str, str] = field(default_factory=dict)
    tokenizer: str = ""
    #: what the loader would assume or print
    notices: list[str] = field(default_factory=list)
    #: what would stop the loader (with what to do)
    errors: list[str] = field(default_factory=list)
    #: backbone-specific facts (name -> value), printed one per line
    details: dict = field(default_factory=dict)

    @property
    def loadable(self) -> bool:
        return not self.errors

    def to_dict(self) -> dict:
        d = asdict(self)
        d["memory"] = self.memory.to_dict()
        d["loadable"] = self.loadable
        return d

    def lines(self) -> list[str]:
        m = self.memory
        fits = {None: "", True: " (fits)", False: " (does NOT fit)"}[m.fits]
        out = [f"checkpoint   {self.directory}",
               f"backbone     {self.backbone} ({self.layout} layout)",
               f"state/action {self.state_dim} / {self.action_dim}"]
        out += [f"{k:<12} {v}" for k, v in self.details.items()]
        out += [f"stats        {k}: {v}" for k, v in self.stats.items()]
        if self.tokenizer:
            out.append(f"tokenizer    {self.tokenizer}")
        out += [f"parameters   {self.parameters:,} ({self.trainable_parameters:,} trainable)",
                f"edit memory  {gib(m.total)} on {m.device} in {m.dtype}{fits}: weights {gib(m.weights)} + "
                f"gradients {gib(m.gradients)} + AdamW {gib(m.optimizer)} + activations ~{gib(m.activations)}"
                + (f" (device has {gib(m.capacity)})" if m.capacity else "")]
        out += [f"notice       {n}" for n in self.notices]
        out += [f"ERROR        {e}" for e in self.errors]
        return out

    def format(self) -> str:
        return "\n".join(self.lines())


def generic_summary(directory: Path, backbone: str, *, device: str = "cuda", dtype: str = "float32") -> CheckpointSummary:
    """Parameter count and memory of any safetensors checkpoint (every floating tensor counted as trainable)."""
    tensors, _, _ = read_weights_header(directory)
    cfg = read_json(Path(directory) / "config.json")
    n = sum(t.numel for t in tensors.values() if t.dtype.startswith(("F", "BF")))
    # the backbone's own layout when the checkpoint names it (as ours do); otherwise nothing is known of it
    layout = "more" if _declared_type(Path(directory)) == backbone else "unrecognised"
    return CheckpointSummary(
        directory=str(directory), backbone=backbone, layout=layout, parameters=n, trainable_parameters=n,
        memory=estimate_edit_memory(n, n, dtype=dtype, device=device),
        state_dim=cfg.get("state_dim") or cfg.get("obs_dim"), action_dim=cfg.get("action_dim"),
        notices=["no backbone-specific inspection: every floating tensor counted as trainable, activations not "
                 "estimated"])


# ------------------------------------------------------------------------------------------------ dispatch
def _declared_type(directory: Path) -> str | None:
    """The backbone a checkpoint names: ``type`` in ``config.json``, else in the safetensors metadata."""
    t = read_json(directory / "config.json").get("type")
    if t:
        return str(t)
    try:
        return read_weights_header(directory)[1].get("type")
    except InspectError:
        return None


def detect_backbone(directory: str | Path, registry=None) -> str:
    """The registered backbone a checkpoint belongs to: the one it names, else the first whose class says it
    ``claims_checkpoint(directory)`` (e.g. π0.5 for openpi exports, which name none)."""
    from .plugin_api.manager import default_registry

    directory, registry = Path(directory), registry or default_registry()
    names = registry.names("backbone")
    declared = _declared_type(directory)
    if declared in names:
        return declared
    for name in names:
        claims = getattr(registry.get("backbone", name).cls, "claims_checkpoint", None)
        if callable(claims) and claims(directory):
            return name
    raise InspectError(f"{directory}: no installed backbone recognises this checkpoint (it names "
                       f"{declared!r}; installed backbones: {', '.join(names) or 'none'})")


def inspect_checkpoint(directory: str | Path, *, device: str = "cuda", dtype: str = "float32", batch_size: int = 32,
                       gradient_checkpointing: bool = False, backbone: str | None = None, options: dict | None = None,
                       registry=None) -> CheckpointSummary:
    """Describe ``directory`` without allocating its weights, dispatching on the backbone it belongs to
    (``backbone`` names it explicitly; ``options`` are that backbone's constructor options, as in a spec)."""
    from .plugin_api.manager import default_registry

    directory = Path(directory)
    if not directory.is_dir():
        raise InspectError(f"{directory} is not a directory")
    registry = registry or default_registry()
    name = backbone or detect_backbone(directory, registry)
    instance = registry.create("backbone", name, options or {})
    inspect = getattr(instance, "inspect", None)
    if callable(inspect):
        return inspect(directory, device=device, dtype=dtype, batch_size=batch_size,
                       gradient_checkpointing=gradient_checkpointing)
    return generic_summary(directory, name, device=device, dtype=dtype)
