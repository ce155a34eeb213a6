"""The ``learned`` labeler: a trajectory-level mode classifier trained on a small annotated subset.

For data where no geometry rule exists and only a few episodes were annotated by hand: the annotated subset (e.g.
10 episodes per mode) trains a small MLP on the trajectory of one observation key, resampled to a fixed number of
time points; it then labels the other episodes, leaving an episode unlabeled when its most likely mode has a
probability below ``threshold``. Its held-out accuracy (k-fold cross-validation on the annotated subset) is
reported in ``self.report``.

Where the annotated subset comes from:

* ``dataset``: a dataset directory with stored annotations (its first ``per_mode`` episodes of each mode), e.g.
  to label closed-loop rollouts from a handful of annotated demonstrations;
* otherwise the episodes being labeled: their stored annotations (first ``per_mode`` per mode), or an
  ``annotations`` file (CSV/JSON episode -> mode, as for the ``annotation`` labeler) naming the annotated ones.
  Annotated episodes keep their annotation.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from more_framework.plugin_api import Episode, Labeler, Task, find_path, load_episodes

from .annotation import read_label_file


def trajectory_features(e: Episode, key: str, points: int, horizon: int | None) -> np.ndarray:
    """The observation ``key`` at ``points`` evenly spaced steps of the first ``horizon`` steps (an episode that
    ends earlier repeats its last step; ``horizon=None``: the whole episode, in normalised time), interpolated
    linearly and flattened."""
    x = np.asarray(e.observations[key], dtype=np.float64).reshape(len(e), -1)
    end = (horizon if horizon is not None else len(x)) - 1
    t = np.minimum(np.linspace(0, end, points), len(x) - 1)
    lo = np.floor(t).astype(int)
    hi = np.minimum(lo + 1, len(x) - 1)
    w = (t - lo)[:, None]
    return ((1 - w) * x[lo] + w * x[hi]).reshape(-1)


class _MLP(nn.Module):
    """Logistic regression (``hidden=0``, the default: robust with a handful of annotated episodes) or a one-hidden-
    layer MLP."""

    def __init__(self, d: int, k: int, hidden: int):
        super().__init__()
        self.net = nn.Linear(d, k) if hidden == 0 else nn.Sequential(nn.Linear(d, hidden), nn.SiLU(),
                                                                      nn.Linear(hidden, k))

    def forward(self, x):
        return self.net(x)


class LearnedLabeler(Labeler):
    """A trajectory classifier trained on a few annotated episodes labels the rest (abstaining when unsure)."""

    name = "learned"

    def __init__(self, dataset: str | None = None, annotations: str | None = None, per_mode: int = 10,
                 threshold: float = 0.8, key: str = "state", points: int = 16, horizon: int | None = 40,
                 hidden: int = 0, epochs: int = 400, lr: float = 3e-2, weight_decay: float = 1e-2,
                 folds: int = 5, seed: int = 0):
        if not 0 < threshold <= 1:
            raise ValueError(f"threshold must be in (0, 1], got {threshold}")
        self.dataset, self.annotations, self.per_mode, self.threshold = dataset, annotations, per_mode, threshold
        self.key, self.points, self.horizon = key, points, horizon
        self.hidden, self.epochs, self.lr, self.weight_decay = hidden, epochs, lr, weight_decay
        self.folds, self.seed = folds, seed
        self.report: dict = {}

    # ------------------------------------------------------------------------------------------- training
    def _fit(self, x: np.ndarray, y: np.ndarray, k: int):
        torch.manual_seed(self.seed)
        # one scale per observation dimension, pooled over time points (a per-feature scale explodes on
        # dimensions that barely move in the few annotated episodes)
        d = x.shape[1] // self.points
        xs = x.reshape(len(x), self.points, d)
        mu = np.tile(xs.mean(axis=(0, 1)), self.points)
        sd = np.tile(xs.std(axis=(0, 1)) + 1e-6, self.points)
        model = _MLP(x.shape[1], k, self.hidden)
        opt = torch.optim.AdamW(model.parameters(), lr=self.lr, weight_decay=self.weight_decay)
        xt, yt = torch.as_tensor((x - mu) / sd, dtype=torch.float32), torch.as_tensor(y)
        for _ in range(self.epochs):
            loss = F.cross_entropy(model(xt), yt)
            opt.zero_grad()
            loss.backward()
            opt.step()
        model.eval()

        def predict(z: np.ndarray) -> np.ndarray:
            with torch.no_grad():
                return torch.softmax(model(torch.as_tensor((z - mu) / sd, dtype=torch.float32)), -1).numpy()
        return predict

    def _cross_validate(self, x: np.ndarray, y: np.ndarray, k: int) -> float | None:
        n = len(y)
        folds = min(self.folds, n)
        if folds < 2:
            return None
        order = np.random.default_rng(self.seed).permutation(n)
        correct = 0
        for f in range(folds):
            test = order[f::folds]
            train = np.setdiff1d(order, test)
            if len(set(y[train])) < k:
                continue
            p = self._fit(x[train], y[train], k)(x[test])
            correct += int((p.argmax(1) == y[test]).sum())
        return correct / n

    def _annotated(self, episodes: Sequence[Episode], task: Task) -> tuple[list[Episode], list[str], dict[int, str]]:
        """(training episodes, their modes, {index in ``episodes``: mode} of annotated episodes being labeled)."""
        if self.dataset:
            src, _ = load_episodes(find_path(self.dataset))
            pairs = [(e, e.annotation) for e in src]
            own = {}
        elif self.annotations:
            table = read_label_file(self.annotations)
            own = {i: m for i, m in table.items() if m is not None and i < len(episodes)}
            pairs = [(episodes[i], m) for i, m in own.items()]
        else:
            pairs = [(e, e.annotation) for e in episodes]
            own = None
        count: dict[str, int] = {}
        train, modes, picked = [], [], {}
        for i, (e, m) in enumerate(pairs):
            if m is None or m not in task.modes or count.get(m, 0) >= self.per_mode:
                continue
            count[m] = count.get(m, 0) + 1
            train.append(e)
            modes.append(m)
            if own is None:
                picked[i] = m
        if own is not None:
            picked = own
        missing = [m for m in task.modes if count.get(m, 0) == 0]
        if missing:
            raise ValueError(f"learned labeler: no annotated episode of {missing} to learn from "
                             f"(give dataset=..., annotations=... or episodes with stored annotations)")
        return train, modes, picked

    def label(self, episodes: Sequence[Episode], task: Task) -> list[str | None]:
        train, modes, annotated = self._annotated(episodes, task)
        k = len(task.modes)
        feats = lambda eps: np.stack([trajectory_features(e, self.key, self.points, self.horizon) for e in eps])
        x, y = feats(train), np.array([task.modes.index(m) for m in modes])
        cv = self._cross_validate(x, y, k)
        predict = self._fit(x, y, k)
        p = predict(feats(episodes))
        out: list[str | None] = []
        for i, row in enumerate(p):
            if i in annotated:
                out.append(annotated[i])
            elif row.max() >= self.threshold:
                out.append(task.modes[int(row.argmax())])
            else:
                out.append(None)
        predicted = [i for i in range(len(episodes)) if i not in annotated]
        self.report = {
            "annotated_episodes": {m: modes.count(m) for m in task.modes},
            "cross_validated_accuracy": cv,
            "threshold": self.threshold,
            "labeled": sum(out[i] is not None for i in predicted),
            "abstained": sum(out[i] is None for i in predicted),
        }
        return out
