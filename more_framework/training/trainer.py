"""Behaviour-cloning training of any backbone from episodes, resumable from periodic training-state snapshots.

The loop is the backbone-agnostic part of Diffusion Policy's recipe: AdamW, cosine schedule with warm-up, an
EMA of the weights (diffusers' ``EMAModel``), random windows from the demonstrations. The backbone supplies the
loss (``policy.bc_loss``) and the default hyper-parameters (``Backbone.default_training``); the recipe's keys,
defaults and validation are in :mod:`more_framework.training.recipe` (``TrainRecipe`` is importable from here too).
"""

from __future__ import annotations

import fcntl
import json
import os
import time
from contextlib import contextmanager
from pathlib import Path

import torch
from diffusers.optimization import get_cosine_schedule_with_warmup
from diffusers.training_utils import EMAModel
from safetensors.torch import load_file, save_file

from ..atomic import atomic_directory, protected_reason
from ..data.windows import Windows
from ..plugin_api.interfaces import Policy
from ..progress import console, progress_bar
from .recipe import TrainRecipe


def _save_state(path: Path, policy, ema: EMAModel, opt, sched, step: int, rng_state, log: list,
                extra: dict | None = None) -> None:
    tensors = {f"model.{k}": v.detach().cpu().contiguous() for k, v in policy.state_dict().items()}
    for i, p in enumerate(ema.shadow_params):
        tensors[f"ema.{i}"] = p.detach().cpu().contiguous()
    opt_state = opt.state_dict()
    for pid, st in opt_state["state"].items():
        for k, v in st.items():
            tensors[f"opt.{pid}.{k}"] = torch.as_tensor(v).detach().cpu().contiguous()
    tensors["rng"] = rng_state.clone()
    meta = {
        "step": step,
        "ema_optimization_step": int(ema.optimization_step),
        "opt_param_groups": opt_state["param_groups"],
        "opt_state_keys": {str(pid): sorted(st) for pid, st in opt_state["state"].items()},
        "sched": sched.state_dict(),
        "log": log,
        **(extra or {}),
    }
    # only a training state (this run's: it holds the lock and checked the key) is ever replaced
    with atomic_directory(path, replace=(path / "state.json").exists()) as tmp:
        save_file(tensors, str(tmp / "state.safetensors"))
        (tmp / "state.json").write_text(json.dumps(meta))


def _load_state(path: Path, policy, ema: EMAModel, opt, sched):
    tensors = load_file(str(path / "state.safetensors"))
    meta = json.loads((path / "state.json").read_text())
    policy.load_state_dict({k[6:]: v for k, v in tensors.items() if k.startswith("model.")})
    for i, p in enumerate(ema.shadow_params):
        p.data.copy_(tensors[f"ema.{i}"])
    ema.optimization_step = meta["ema_optimization_step"]
    state = {int(pid): {k: tensors[f"opt.{pid}.{k}"] for k in keys} for pid, keys in meta["opt_state_keys"].items()}
    opt.load_state_dict({"state": state, "param_groups": meta["opt_param_groups"]})
    sched.load_state_dict(meta["sched"])
    return meta["step"], tensors["rng"], meta["log"]


class StateDirError(ValueError):
    """A training state directory that cannot be used: not a training state, or in use by another training."""


def check_state_dir(state_dir: str | Path) -> Path:
    """Refuse, before any work, a ``state_dir`` that training would write over although it is not a training
    state (it exists, is not empty and has no ``state.json``), is a protected directory (the working directory,
    home, ...), or is locked by another training in progress (:class:`StateDirError`)."""
    state_dir = Path(state_dir)
    reason = protected_reason(state_dir)
    if reason:
        raise StateDirError(f"state_dir {state_dir} is {reason}; give training its own state_dir")
    if os.path.lexists(state_dir):
        if not state_dir.is_dir():
            raise StateDirError(f"state_dir {state_dir} exists and is not a directory; give another state_dir")
        if any(state_dir.iterdir()) and not (state_dir / "state.json").exists():
            raise StateDirError(f"state_dir {state_dir} exists, is not empty and is not a training state (no "
                                "state.json): training would replace it; give another state_dir")
    if _lock_path(state_dir).exists() and _lock_path(state_dir).resolve() not in _HELD:
        with lock_state_dir(state_dir):  # fails at once if another training holds it
            pass
    return state_dir


#: locks this process holds: lock file -> [fd, depth] (a flock is per open file, so re-entry reuses the fd)
_HELD: dict[Path, list] = {}


def _lock_path(state_dir: Path) -> Path:
    """The lock file of a state directory: beside it, since the directory itself is replaced at each snapshot."""
    state_dir = Path(os.path.abspath(state_dir))
    return state_dir.parent / f".{state_dir.name}.lock"


@contextmanager
def lock_state_dir(state_dir: str | Path):
    """Hold an exclusive lock on ``state_dir`` (a ``flock`` of the hidden file ``.NAME.lock`` beside it, released
    when the process ends however it ends). A second training of the same state directory fails at once with a
    :class:`StateDirError` instead of taking the other's snapshots. Re-entrant within a process. The lock file
    is left in place (removing it would race with another process locking it)."""
    lock = _lock_path(Path(state_dir))
    key = lock.resolve() if lock.exists() else lock
    if key in _HELD:
        _HELD[key][1] += 1
        try:
            yield
        finally:
            _HELD[key][1] -= 1
        return
    lock.parent.mkdir(parents=True, exist_ok=True)
    fd = os.open(lock, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.pread(fd, 64, 0).decode(errors="replace").strip() or "unknown"
            raise StateDirError(f"state_dir {state_dir} is in use by another training (process {holder}); wait "
                                "for it to finish or give this run another state_dir") from None
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        key = lock.resolve()
        _HELD[key] = [fd, 1]
        try:
            yield
        finally:
            del _HELD[key]
    finally:
        os.close(fd)  # releases the flock


def read_state_meta(state_dir: Path) -> dict | None:
    """The metadata of the training snapshot in ``state_dir`` (None if there is none)."""
    p = Path(state_dir) / "state.json"
    return json.loads(p.read_text()) if p.exists() else None


def train_policy(policy: Policy, windows: Windows, recipe: TrainRecipe, *, seed: int = 0,
                 state_dir: str | Path | None = None, description: str = "train", state_key: str | None = None,
                 code: dict | None = None) -> dict:
    """Train ``policy`` in place on ``windows``; at the end its weights are the EMA weights.

    With ``state_dir`` a snapshot is written every ``checkpoint_every`` steps and a later call with the same
    ``state_dir`` resumes from it; ``state_key`` (a fingerprint of the spec, data and recipe) is stored with the
    snapshot, and a snapshot with another key is refused rather than resumed. The state directory is locked
    for the whole training (:func:`lock_state_dir`), and one that is not a training state is refused
    (:func:`check_state_dir`). Returns a summary with the loss
    curve, the total wall time over every segment of an interrupted-and-resumed training, and the segments
    (each with the commit of the code it ran on, from ``code``)."""
    torch.manual_seed(seed)
    policy.train()
    # a policy that does not subclass the Policy interface trains every parameter
    chosen = policy.trainable_parameters() if hasattr(policy, "trainable_parameters") else policy.parameters()
    trainable = {id(p) for p in chosen}
    for p in policy.parameters():
        p.requires_grad_(id(p) in trainable)
    params = [p for p in policy.parameters() if p.requires_grad]
    opt = torch.optim.AdamW(params, lr=recipe.lr, betas=recipe.betas, weight_decay=recipe.weight_decay)
    sched = get_cosine_schedule_with_warmup(opt, recipe.warmup_steps, recipe.steps)
    ema = EMAModel(params, decay=recipe.ema_max_decay, use_ema_warmup=True, power=recipe.ema_power)
    gen = torch.Generator().manual_seed(seed)
    if not state_dir:
        return _train_loop(policy, windows, recipe, params, opt, sched, ema, gen, None, description, state_key,
                           code)
    state_dir = check_state_dir(state_dir)
    with lock_state_dir(state_dir):  # held until the last snapshot is written
        check_state_dir(state_dir)  # again, now that no other training can change it
        return _train_loop(policy, windows, recipe, params, opt, sched, ema, gen, state_dir, description,
                           state_key, code)


def _train_loop(policy, windows, recipe: TrainRecipe, params, opt, sched, ema, gen, state_dir: Path | None,
                description: str, state_key: str | None, code: dict | None) -> dict:
    """The training loop of :func:`train_policy`: resume from ``state_dir``'s snapshot, train, snapshot."""
    step, log, segments = 0, [], []
    meta = read_state_meta(state_dir) if state_dir else None
    if meta is not None:
        if state_key is not None and meta.get("key") != state_key:
            raise ValueError(f"{state_dir} holds the training state of another run (its spec, data or recipe "
                             "differ from this one's); give this run another state_dir, or remove that one if "
                             "it is no longer needed")
        step, rng, log = _load_state(state_dir, policy, ema, opt, sched)
        segments = list(meta.get("segments", []))
        gen.set_state(rng)
        console.print(f"resuming training from step {step} ({state_dir})")
    here = {"start_step": step, "git_commit": (code or {}).get("git_commit"),
            "git_dirty": (code or {}).get("git_dirty"), "wall_s": 0.0}
    n = len(windows)
    t0, run_loss, run_n = time.time(), 0.0, 0
    with progress_bar(total=recipe.steps, description=description) as bar:
        bar.update(completed=step)  # resumed: the steps done before
        while step < recipe.steps:
            idx = torch.randint(0, n, (recipe.batch_size,), generator=gen)
            loss = policy.bc_loss(windows.batch(idx), generator=gen).mean()
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            sched.step()
            ema.step(params)
            step += 1
            run_loss += loss.detach().item()
            run_n += 1
            bar.advance(1)
            if step % recipe.log_every == 0 or step == recipe.steps:
                log.append({"step": step, "loss": run_loss / run_n, "lr": sched.get_last_lr()[0],
                            "elapsed_s": time.time() - t0})
                bar.update(description=f"{description} loss {run_loss / run_n:.4f}")
                run_loss, run_n = 0.0, 0
            if state_dir and (step % recipe.checkpoint_every == 0) and step < recipe.steps:
                seg = {**here, "end_step": step, "wall_s": time.time() - t0}
                _save_state(state_dir, policy, ema, opt, sched, step, gen.get_state(), log,
                            {"key": state_key, "segments": segments + [seg]})
    ema.copy_to(params)
    policy.eval()
    segments = segments + [{**here, "end_step": step, "wall_s": time.time() - t0}]
    return {"steps": step, "log": log, "wall_s": float(sum(x["wall_s"] for x in segments)), "segments": segments}
