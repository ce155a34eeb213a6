"""The temporary mode classifier g_phi of MoRE (paper appendix A.1).

An MLP with three hidden blocks of width 256, each Linear -> LayerNorm -> SiLU, then a Linear layer to K mode
logits. Trained with AdamW (batch 256, lr 3e-4) on features cached under the original policy; the epoch with the
lowest held-out loss is kept. It is frozen during the edit and discarded afterwards.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

from ..progress import progress_bar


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
    """Supervised mode classification on cached features; selects the epoch with the lowest held-out loss."""
    torch.manual_seed(seed)
    gen = torch.Generator().manual_seed(seed)
    clf = ModeClassifier(x_train.shape[1], num_modes, hidden, blocks)
    opt = torch.optim.AdamW(clf.parameters(), lr=lr, weight_decay=weight_decay)
    best = (float("inf"), -1, None)
    history = []
    bad_epochs = 0
    with progress_bar(total=max_epochs, description="mode classifier") as bar:
        for epoch in range(max_epochs):
            clf.train()
            perm = torch.randperm(len(x_train), generator=gen)
            for i in range(0, len(perm), batch_size):
                idx = perm[i:i + batch_size]
                loss = F.cross_entropy(clf(x_train[idx]), y_train[idx])
                opt.zero_grad(set_to_none=True)
                loss.backward()
                opt.step()
            vl, va = _evaluate(clf, x_val, y_val)
            history.append({"epoch": epoch, "val_loss": vl, "val_accuracy": va})
            bar.advance(1)
            if vl < best[0]:
                best = (vl, epoch, copy.deepcopy(clf.state_dict()))
                bad_epochs = 0
            else:
                bad_epochs += 1
                if bad_epochs >= patience:
                    break
    clf.load_state_dict(best[2])
    clf.eval()
    for p in clf.parameters():
        p.requires_grad_(False)
    vl, va = _evaluate(clf, x_val, y_val)
    _, ta = _evaluate(clf, x_train, y_train)
    return ClassifierResult(clf, best[1], vl, va, ta, history)
