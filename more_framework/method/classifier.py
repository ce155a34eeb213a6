"""The temporary mode classifier g_phi of MoRE (paper appendix A.1).

An MLP with three hidden blocks of width 256, each Linear -> LayerNorm -> SiLU, then a Linear layer to K mode
logits. Trained with AdamW (batch 256, lr 3e-4) on features cached under the original policy; the epoch with the
lowest held-out loss is kept. It is frozen during the edit and discarded afterwards.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

from ..training.fine_tune import fine_tune


class ModeClassifier(nn.Module):
    def __init__(self, in_dim: int, num_modes: int, hidden: int = 256, blocks: int = 3):
        super().__init__()
        layers, d = [], in_dim
        for _ in range(blocks):
            layers += [nn.Linear(d, hidden), nn.LayerNorm(hidden), nn.SiLU()]
            d = hidden
        layers.append(nn.Linear(d, num_modes))
        self.net = nn.Sequential(*layers)

    def forward(self, features: torch.Tensor) -> torch.Tensor:
        return self.net(features)


@dataclass
class ClassifierResult:
    classifier: ModeClassifier
    best_epoch: int
    val_loss: float
    val_accuracy: float
    train_accuracy: float
    history: list[dict]


def _evaluate(clf, x, y, batch: int = 4096) -> tuple[float, float]:
    clf.eval()
    loss, correct = 0.0, 0
    with torch.no_grad():
        for i in range(0, len(x), batch):
            z = clf(x[i:i + batch])
            loss += float(F.cross_entropy(z, y[i:i + batch], reduction="sum"))
            correct += int((z.argmax(-1) == y[i:i + batch]).sum())
    return loss / max(len(x), 1), correct / max(len(x), 1)


def train_classifier(x_train: torch.Tensor, y_train: torch.Tensor, x_val: torch.Tensor, y_val: torch.Tensor,
                     num_modes: int, *, hidden: int = 256, blocks: int = 3, lr: float = 3e-4,
                     weight_decay: float = 1e-2, batch_size: int = 256, max_epochs: int = 60, patience: int = 8,
                     seed: int = 0) -> ClassifierResult:
    """Supervised mode classification on cached features; selects the epoch with the lowest held-out loss.

    An epoch is one fresh permutation of the training set in batches of ``batch_size``; the held-out loss is
    checked after each, and training stops after ``patience`` epochs in a row without a new best."""
    if not len(x_train):
        raise ValueError("the mode classifier has no training features")
    torch.manual_seed(seed)
    gen = torch.Generator().manual_seed(seed)
    clf = ModeClassifier(x_train.shape[1], num_modes, hidden, blocks)
    per_epoch = math.ceil(len(x_train) / batch_size)
    perm = None

    def train_step(step: int) -> torch.Tensor:
        nonlocal perm
        i = (step - 1) % per_epoch
        if i == 0:  # an epoch starts: its permutation is drawn before its batches
            clf.train()
            perm = torch.randperm(len(x_train), generator=gen)
        idx = perm[i * batch_size:(i + 1) * batch_size]
        return F.cross_entropy(clf(x_train[idx]), y_train[idx])

    def held_out():
        vl, va = _evaluate(clf, x_val, y_val)
        return vl, {"val_accuracy": va}

    r = fine_tune(clf, train_step, held_out, steps=max_epochs * per_epoch, val_every=per_epoch, lr=lr,
                  weight_decay=weight_decay, patience=patience, description="mode classifier")
    history = [{"epoch": h["step"] // per_epoch - 1, "val_loss": h["val_loss"], "val_accuracy": h["val_accuracy"]}
               for h in r.history]
    clf.eval()
    for p in clf.parameters():
        p.requires_grad_(False)
    vl, va = _evaluate(clf, x_val, y_val)
    _, ta = _evaluate(clf, x_train, y_train)
    return ClassifierResult(clf, r.best_step // per_epoch - 1, vl, va, ta, history)
