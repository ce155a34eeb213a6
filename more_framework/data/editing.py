"""The editing data D_edit: labeled episodes (demonstrations or base-policy rollouts) cut into windows and split
by episode into a training and a held-out part (per mode, so every mode is in both)."""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass

import numpy as np
import torch

from ..eval.rollout import rollout_policy
from ..plugin_api.interfaces import Labeler, Policy, Task
from ..zoo.provenance import dataset_fingerprint, episodes_fingerprint
from .episodes import Episode, load_episodes
from .windows import Windows, make_windows


@dataclass
class EditingData:
    episodes: list[Episode]
    labels: list[str]                 # one mode per kept episode
    modes: list[str]                  # classifier order
    train_episodes: list[int]
    val_episodes: list[int]
    train: Windows
    val: Windows
    summary: dict
    fingerprint: str

    def split_by_target(self, target: tuple[str, ...], part: str) -> tuple[Windows, Windows]:
        """(desired, undesired) windows of the ``train`` or ``val`` part for desired set ``target``."""
        w = self.train if part == "train" else self.val
        idx = torch.tensor([self.modes.index(m) for m in target])
        des = torch.isin(w.mode, idx)
        return w.subset(des), w.subset(~des & (w.mode >= 0))


def _select(episodes: list[Episode], labels: list[str | None], modes: list[str], only_successful: bool,
            per_mode: dict[str, int] | None) -> tuple[list[int], dict]:
    dropped = Counter()
    kept: list[int] = []
    count = Counter()
    for i, (e, m) in enumerate(zip(episodes, labels)):
        if only_successful and not e.success:
            dropped["failed"] += 1
            continue
        if m is None:
            dropped["unlabeled"] += 1
            continue
        if per_mode is not None:
            if m not in per_mode or count[m] >= per_mode[m]:
                dropped["over per_mode"] += 1
                continue
        count[m] += 1
        kept.append(i)
    if per_mode:
        short = {m: (count[m], n) for m, n in per_mode.items() if count[m] < n}
        if short:
            raise ValueError("data.per_mode asks for more episodes than the data has: "
                             + ", ".join(f"{m}: {have} of {want}" for m, (have, want) in short.items()))
    return kept, dict(dropped)


def _split(labels: list[str], val_fraction: float, seed: int) -> tuple[list[int], list[int]]:
    rng = np.random.default_rng(seed)
    train, val = [], []
    for m in sorted(set(labels)):
        idx = [i for i, l in enumerate(labels) if l == m]
        rng.shuffle(idx)
        n_val = max(1, int(round(val_fraction * len(idx)))) if len(idx) > 1 else 0
        val += idx[:n_val]
        train += idx[n_val:]
    return sorted(train), sorted(val)


def build_editing_data(task: Task, labeler: Labeler, policy: Policy, data_spec, modes: list[str],
                       seed: int = 0, dataset_path=None, min_modes: int = 2) -> EditingData:
    """Collect (or read), label, filter, split and window the editing data of a spec's ``data`` section
    (``dataset_path``: where its dataset directory or LeRobotDataset root was found). It must hold episodes of
    ``min_modes`` modes at least (the classifier needs two)."""
    source_summary = None
    if data_spec.source == "demos":
        episodes, meta = load_episodes(dataset_path)
        if meta.get("task") not in (None, task.name):
            raise ValueError(f"dataset {dataset_path} is for task {meta.get('task')!r}, not {task.name!r}")
        fingerprint = dataset_fingerprint(dataset_path)
        per_mode = data_spec.per_mode
    elif data_spec.source == "lerobot":
        from .lerobot_episodes import load_lerobot_episodes

        root = dataset_path or data_spec.root
        episodes, source_summary = load_lerobot_episodes(data_spec, modes, root=root)
        fingerprint = dataset_fingerprint(root)
        per_mode = data_spec.per_mode
    else:
        seeds = list(range(data_spec.seed_start, data_spec.seed_start + data_spec.count))
        episodes = rollout_policy(task, policy, seeds, split=data_spec.split, sample_seed=seed,
                                  description="editing rollouts of the base policy")
        fingerprint = episodes_fingerprint(episodes)
        per_mode = None
    labels = labeler.label(episodes, task)
    for i, m in enumerate(labels):
        if m is not None and m not in modes:
            raise ValueError(f"labeler {labeler.name!r} gave episode {i} the mode {m!r}, not one of {modes}")
    kept, dropped = _select(episodes, labels, modes, data_spec.only_successful, per_mode)
    episodes = [episodes[i] for i in kept]
    labels = [labels[i] for i in kept]
    if len(set(labels)) < min_modes:
        need = "MoRE needs at least two modes to train its classifier" if min_modes == 2 else \
            f"at least {min_modes} mode(s) are needed"
        raise ValueError(f"the editing data has episodes of {sorted(set(labels))} only; {need} (dropped: {dropped})")
    train_eps, val_eps = _split(labels, data_spec.val_fraction, seed)
    mode_idx = [modes.index(m) for m in labels]

    def windows(idx):
        return make_windows([episodes[i] for i in idx], policy.n_obs_steps, policy.horizon,
                            modes=[mode_idx[i] for i in idx])

    train_w, val_w = windows(train_eps), windows(val_eps)
    # window episode indices refer to the kept list
    train_w.episode = torch.tensor(train_eps)[train_w.episode]
    val_w.episode = torch.tensor(val_eps)[val_w.episode]
    summary = {
        "source": data_spec.source,
        "episodes": dict(Counter(labels)),
        "train_episodes": dict(Counter(labels[i] for i in train_eps)),
        "val_episodes": dict(Counter(labels[i] for i in val_eps)),
        "dropped": dropped,
        "train_windows": len(train_w),
        "val_windows": len(val_w),
    }
    if source_summary is not None:
        summary["dataset"] = source_summary
    if getattr(labeler, "report", None):
        summary["labeler"] = labeler.report
    return EditingData(episodes, labels, list(modes), train_eps, val_eps, train_w, val_w, summary, fingerprint)
