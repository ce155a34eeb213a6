"""GPU benchmark of a MoRE edit of π0.5 at full width: steps per second and peak memory, beside the estimate.

A π0.5 with the published widths (PaliGemma's Gemma 2B decoder and 257k vocabulary, the Gemma 300M action expert,
SigLIP So400m at 224 px, two cameras) and a reduced depth is edited for a few steps with MoRE's objective (the
backbone's flow-matching loss on a desired batch plus the redirect loss of a frozen mode classifier on the
``vla_prefix_pool`` features of an undesired batch), under the spec's ``runtime`` section as the engine applies
it (:mod:`more_framework.runtime`: weights in the runtime dtype, gradient checkpointing, trainable parts, LoRA),
on synthetic observations. Weights start from the model's own initialisation: the benchmark measures speed and
memory, not behaviour. After the steps the edited policy is finalized (LoRA merged, the base's dtype) and
compared with the base's network.

    python benchmarks/bench_pi05_gpu.py                         # cuda, bfloat16, checkpointing, depth 6, batch 8
    python benchmarks/bench_pi05_gpu.py --depth 18 --steps 10    # the full depth
    python benchmarks/bench_pi05_gpu.py --lora-rank 16 --name pi05_gpu_lora
    python benchmarks/bench_pi05_gpu.py --tiny --results-dir /tmp/bench   # a tiny model on the CPU (the tests)

writes <results-dir>/<name>.json (the record: numbers, machine, the code fingerprint taken at the start; default
benchmarks/results/pi05_gpu.json) and <name>.md rendered from it (scripts/bench_render.py).
"""

from __future__ import annotations

import argparse
import copy
import json
import os
import platform
import resource
import sys
import time
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "scripts"))

from bench_render import render  # noqa: E402

from more_framework.atomic import write_text_atomic  # noqa: E402
from more_framework.data.text import encode_instruction  # noqa: E402
from more_framework.inspect import estimate_edit_memory  # noqa: E402
from more_framework.method.classifier import ModeClassifier  # noqa: E402
from more_framework.method.edit import EditSettings, objective_on_batch  # noqa: E402
from more_framework.method.losses import target_mask  # noqa: E402
from more_framework.records import modules_used  # noqa: E402
from more_framework.runtime import finalize_policy, prepare_policy, resolve_device  # noqa: E402
from more_framework.spec.schema import RuntimeSection  # noqa: E402
from more_framework.zoo.provenance import code_fingerprint  # noqa: E402
from more_plugins.pi05.backbone import Pi05Backbone  # noqa: E402
from more_plugins.pi05.config import BYTE_TOKENIZER, Pi05Config  # noqa: E402
from more_plugins.pi05.features import VLAPrefixPool  # noqa: E402
from more_plugins.pi05.inspect import activation_bytes  # noqa: E402
from more_plugins.pi05.policy import Pi05Policy  # noqa: E402

#: the benchmark kind scripts/bench_render.py renders this record with
KIND = "pi05_gpu_edit"
CAMERAS = ("image", "wrist_image")


def config(depth: int, vision_depth: int, tiny: bool) -> Pi05Config:
    """The published π0.5 widths at ``depth`` Gemma layers (both stacks) and ``vision_depth`` SigLIP layers; the
    byte tokenizer (any ids below 259 index the real vocabulary; no tokenizer file is needed for timing)."""
    if tiny:
        return Pi05Config.tiny(image_keys=CAMERAS, action_dim=7, state_dim=8, max_action_dim=8, chunk_size=8,
                               n_action_steps=8, tokenizer_max_length=128)
    return Pi05Config(action_dim=7, state_dim=8, image_keys=CAMERAS, depth=depth, expert_depth=depth,
                      vision_depth=vision_depth, tokenizer_path=BYTE_TOKENIZER)


def batch(cfg: Pi05Config, n: int, seed: int, mode: int) -> dict:
    """Synthetic windows as the engine builds them (CPU tensors, one observation step)."""
    g = torch.Generator().manual_seed(seed)
    size = max(cfg.image_size, 32)
    obs = {k: torch.randint(0, 256, (n, 1, size, size, 3), generator=g, dtype=torch.uint8) for k in cfg.image_keys}
    obs["state"] = torch.rand(n, 1, cfg.state_dim, generator=g) * 2 - 1
    text = torch.as_tensor(encode_instruction("pick up the knife and hand it over handle first"))
    obs["instruction"] = text.expand(n, 1, -1).clone()
    return {"obs": obs, "action": torch.rand(n, cfg.chunk_size, cfg.action_dim, generator=g) * 2 - 1,
            "mode": torch.full((n,), mode, dtype=torch.long)}


def device_name(device: torch.device) -> str:
    if device.type == "cuda":
        return torch.cuda.get_device_name(device)
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown CPU"


def parse(argv: list[str]) -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--tiny", action="store_true", help="a tiny π0.5 on the CPU in float32 (checks the script)")
    ap.add_argument("--device", default=None, help="runtime.device (default cuda; cpu with --tiny)")
    ap.add_argument("--dtype", default=None, help="runtime.dtype (default bfloat16; float32 with --tiny)")
    ap.add_argument("--no-gradient-checkpointing", action="store_true")
    ap.add_argument("--trainable", default="editable", help="runtime.trainable (comma-separated groups)")
    ap.add_argument("--lora-rank", type=int, default=None, help="runtime.lora.rank (default: no LoRA)")
    ap.add_argument("--depth", type=int, default=6, help="Gemma layers of both stacks (π0.5: 18)")
    ap.add_argument("--vision-depth", type=int, default=6, help="SigLIP layers (π0.5: 27)")
    ap.add_argument("--batch-size", type=int, default=8, help="windows per loss term (retain and redirect each)")
    ap.add_argument("--steps", type=int, default=5, help="timed edit steps (after one warm-up step)")
    ap.add_argument("--lr", type=float, default=2.5e-5)
    ap.add_argument("--name", default="pi05_gpu", help="record name: <results-dir>/<name>.json and .md")
    ap.add_argument("--results-dir", default=str(ROOT / "benchmarks" / "results"))
    ap.add_argument("--overwrite", action="store_true", help="replace an existing record of that name")
    a = ap.parse_args(argv)
    if a.tiny:
        a.device, a.dtype = a.device or "cpu", a.dtype or "float32"
        a.batch_size, a.steps = min(a.batch_size, 2), min(a.steps, 2)
    a.device, a.dtype = a.device or "cuda", a.dtype or "bfloat16"
    return a


def main(argv: list[str] | None = None) -> int:
    a = parse(sys.argv[1:] if argv is None else argv)
    os.environ.setdefault("MORE_PROGRESS", "0")
    groups = [g for g in a.trainable.split(",") if g]
    runtime = RuntimeSection(device=a.device, dtype=a.dtype, gradient_checkpointing=not a.no_gradient_checkpointing,
                             trainable=groups[0] if len(groups) == 1 else groups,
                             lora=None if a.lora_rank is None else {"rank": a.lora_rank})
    res_dir = Path(a.results_dir)
    record = res_dir / f"{a.name}.json"
    if record.exists() and not a.overwrite:  # checked before any work; a record is never replaced silently
        print(f"{record} exists: choose another --name, or pass --overwrite")
        return 2
    device = resolve_device(runtime.device)
    if device.type == "cuda" and not torch.cuda.is_available():
        print("this benchmark needs a CUDA device (or --tiny for the CPU)")
        return 2
    backbone, extractor = Pi05Backbone(), VLAPrefixPool()
    code = code_fingerprint([backbone, extractor])  # before any work
    started = time.strftime("%Y-%m-%dT%H:%M:%S%z")
    cfg = config(a.depth, a.vision_depth, a.tiny)
    torch.manual_seed(0)
    if device.type == "cuda":
        torch.cuda.reset_peak_memory_stats(device)
    t0 = time.perf_counter()
    with torch.device(device):
        base = Pi05Policy(cfg).eval()  # float32, as the loader gives it
    runtime_base = prepare_policy(base, runtime, seed=0)
    policy = copy.deepcopy(runtime_base).train()  # what a method edits (ctx.base deep-copied)
    params = policy.editable_parameters()
    for p in policy.parameters():
        p.requires_grad_(False)
    for p in params:
        p.requires_grad_(True)
    classifier = ModeClassifier(cfg.width, 2).to(device)
    for p in classifier.parameters():
        p.requires_grad_(False)
    optimizer = torch.optim.AdamW(params, lr=a.lr)
    settings = EditSettings(gamma=0.005, tau=1.0, batch_size=a.batch_size)
    in_target = target_mask([0], 2)
    setup_s = time.perf_counter() - t0
    if device.type == "cuda":
        torch.cuda.synchronize(device)
        after_setup = torch.cuda.memory_allocated(device)

    def step(i: int) -> float:
        des, und = batch(cfg, a.batch_size, 2 * i, 0), batch(cfg, a.batch_size, 2 * i + 1, 1)
        terms = objective_on_batch(policy, extractor, classifier, des, und, in_target, settings,
                                   generator=torch.Generator().manual_seed(i))
        optimizer.zero_grad(set_to_none=True)
        terms.total.backward()
        optimizer.step()
        return float(terms.total.detach())

    losses = [step(0)]  # warm-up: kernels, allocator
    if device.type == "cuda":
        torch.cuda.synchronize(device)
    t0 = time.perf_counter()
    for i in range(1, a.steps + 1):
        losses.append(step(i))
    if device.type == "cuda":
        torch.cuda.synchronize(device)
    wall = time.perf_counter() - t0
    peak = torch.cuda.max_memory_allocated(device) if device.type == "cuda" else None
    optimizer.zero_grad(set_to_none=True)
    policy.eval()
    edited = finalize_policy(policy, base, {})
    a_sd, b_sd = base.state_dict(), edited.state_dict()
    same = list(a_sd) == list(b_sd) and all(a_sd[k].shape == b_sd[k].shape and a_sd[k].dtype == b_sd[k].dtype
                                            for k in a_sd)
    n_params = sum(p.numel() for p in runtime_base.parameters())
    n_trained = sum(p.numel() for p in params)
    act = activation_bytes(cfg, 2 * a.batch_size, runtime.dtype, runtime.gradient_checkpointing)
    est = estimate_edit_memory(n_params, n_trained, dtype=runtime.dtype, device=str(device), activations=act)
    out = {
        "benchmark": KIND,
        "machine": {"device": device_name(device), "device_type": device.type, "torch": torch.__version__,
                    "cuda": torch.version.cuda, "torch_threads": torch.get_num_threads(),
                    "python": platform.python_version(), "load_average_1min_at_end": os.getloadavg()[0]},
        "tiny": a.tiny,
        "model": {"depth": cfg.depth, "vision_depth": cfg.vision_depth, "width": cfg.width,
                  "expert_width": cfg.expert_width, "vocab_size": cfg.vocab_size, "cameras": len(cfg.image_keys),
                  "image_size": cfg.image_size, "prefix_tokens": cfg.prefix_length, "chunk_size": cfg.chunk_size},
        "runtime": runtime.model_dump(),
        "parameters": n_params, "trained_parameters": n_trained,
        "batch_size_per_term": a.batch_size, "steps": a.steps, "lr": a.lr,
        "setup_s": setup_s, "wall_s": wall, "s_per_step": wall / a.steps, "steps_per_s": a.steps / wall,
        "losses": losses,
        "peak_memory_bytes": peak,
        "memory_after_setup_bytes": after_setup if device.type == "cuda" else None,
        "peak_rss_bytes": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024,
        "estimate": est.to_dict(),
        "same_network": same,
        "command": "python benchmarks/bench_pi05_gpu.py " + " ".join(sys.argv[1:] if argv is None else argv),
        "date": time.strftime("%Y-%m-%d"),
        "code": code, "started": started, "modules_used": modules_used(),
    }
    res_dir.mkdir(parents=True, exist_ok=True)
    write_text_atomic(record, json.dumps(out, indent=1, default=float) + "\n", replace=a.overwrite)
    md = render(out, a.name)
    write_text_atomic(res_dir / f"{a.name}.md", md, replace=True)  # the page is rendered from the record
    print(md)
    return 0


if __name__ == "__main__":
    sys.exit(main())
