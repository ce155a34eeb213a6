"""MoRE end to end for one training seed: cache features under the base policy, fit the classifier, edit."""

from __future__ import annotations

import torch

from ..data.editing import EditingData
from ..data.windows import Windows
from ..plugin_api.interfaces import FeatureExtractor, Policy
from .classifier import ClassifierResult, train_classifier
from .edit import EditResult, EditSettings, run_edit, with_frozen_inputs
from .losses import target_mask


@torch.no_grad()
def cache_features(extractor: FeatureExtractor, policy: Policy, windows: Windows, draws: int, seed: int,
                   batch_size: int = 1024) -> tuple[torch.Tensor, torch.Tensor]:
    """Features of every window under ``policy``, ``draws`` times with fresh randomness (for Diffusion Policy:
    a new diffusion step and noise each time); returns ``(features, mode labels)``."""
    policy.eval()
    gen = torch.Generator().manual_seed(seed)
    xs, ys = [], []
    for _ in range(draws):
        for i in range(0, len(windows), batch_size):
            b = windows.batch(torch.arange(i, min(i + batch_size, len(windows))))
            xs.append(extractor.features(policy, b, generator=gen).float().cpu())  # the classifier trains on the CPU
            ys.append(b["mode"])
    return torch.cat(xs), torch.cat(ys)


def fit_mode_classifier(extractor: FeatureExtractor, base: Policy, data: EditingData, cfg, seed: int
                        ) -> ClassifierResult:
    """Train g_phi on features of the original policy (cached), select by held-out loss, freeze it. What the
    policy's frozen parts compute is computed once per window (:meth:`Policy.frozen_inputs`), not once per draw."""
    train, val = (with_frozen_inputs(base, w) if cfg.feature_draws > 1 else w for w in (data.train, data.val))
    x_tr, y_tr = cache_features(extractor, base, train, cfg.feature_draws, seed)
    x_va, y_va = cache_features(extractor, base, val, cfg.feature_draws, seed + 1)
    return train_classifier(x_tr, y_tr, x_va, y_va, len(data.modes), hidden=cfg.hidden, blocks=cfg.blocks,
                            lr=cfg.lr, weight_decay=cfg.weight_decay, batch_size=cfg.batch_size,
                            max_epochs=cfg.max_epochs, patience=cfg.patience, seed=seed)


def edit_policy(base: Policy, extractor: FeatureExtractor, classifier: torch.nn.Module, data: EditingData,
                target: tuple[str, ...], cfg, seed: int, anchor_data: EditingData | None = None,
                observe=None) -> EditResult:
    """The gated edit toward desired set ``target``; with ``anchor_data`` (:func:`anchor_rollouts`) the anchor is
    computed on its desired-mode windows; ``observe``: see :func:`~more_framework.method.edit.run_edit`."""
    anchor_windows = None
    if anchor_data is not None:
        a_tr, a_va = anchor_data.split_by_target(target, "train")[0], anchor_data.split_by_target(target, "val")[0]
        if not len(a_tr):
            raise ValueError(f"edit.anchor_rollouts: none of the base policy's kept rollouts is in {list(target)} "
                             f"(modes {anchor_data.summary['episodes']}); more rollouts, or a split where the "
                             "base uses that mode")
        anchor_windows = (a_tr, a_va)
    des_tr, und_tr = data.split_by_target(target, "train")
    des_va, und_va = data.split_by_target(target, "val")
    until = getattr(cfg, "redirect_until_step", None)
    if until is not None:  # redirect only where the mode is decided (edit.redirect_until_step)
        und_tr, und_va = und_tr.subset(und_tr.step < until), und_va.subset(und_va.step < until)
    in_target = target_mask([data.modes.index(m) for m in target], len(data.modes))
    settings = EditSettings(gamma=cfg.gamma, tau=cfg.tau, steps=cfg.steps, lr=cfg.lr,
                            weight_decay=cfg.weight_decay, batch_size=cfg.batch_size, val_every=cfg.val_every,
                            retain=cfg.retain, redirect=cfg.redirect, ema=cfg.ema,
                            patience=cfg.patience, anchor=cfg.anchor,
                            interpolate=getattr(cfg, "interpolate", None))
    return run_edit(base, extractor, classifier, des_tr, und_tr, des_va, und_va, in_target, settings, seed=seed,
                    description=f"MoRE edit -> {'+'.join(target)} (seed {seed})", anchor_windows=anchor_windows,
                    observe=observe)


def anchor_rollouts(task, labeler, base: Policy, cfg, modes: list[str], seed: int) -> EditingData:
    """The base policy's closed-loop rollouts of ``edit.anchor_rollouts`` (``cfg``), labeled, filtered, split and
    windowed as editing data is (:func:`~more_framework.data.editing.build_editing_data`)."""
    from ..data.editing import build_editing_data
    from ..spec.schema import RolloutData

    spec = RolloutData(source="rollouts", count=cfg.count, seed_start=cfg.seed_start, split=cfg.split,
                       only_successful=cfg.only_successful, val_fraction=cfg.val_fraction)
    return build_editing_data(task, labeler, base, spec, list(modes), seed=seed, min_modes=1)
