"""The ``more`` method: MoRE, the paper's method (classifier -> gated edit; the classifier is discarded)."""

from __future__ import annotations

from more_framework.method.more import edit_policy, fit_mode_classifier
from more_framework.plugin_api.interfaces import EditMethod, MethodContext, MethodOutput


class MoREMethod(EditMethod):
    """MoRE: classifier-guided, source-gated mode redirection distilled into the policy weights."""

    name = "more"
    kind = "edited"

    def __init__(self):
        self._classifiers: dict[int, object] = {}

    def prepare(self, ctx: MethodContext, seed: int) -> dict:
        clf = fit_mode_classifier(ctx.extractor, ctx.base, ctx.data, ctx.spec.classifier, seed=seed)
        self._classifiers[seed] = clf
        return {"classifier": {"val_accuracy": clf.val_accuracy, "val_loss": clf.val_loss,
                               "train_accuracy": clf.train_accuracy, "best_epoch": clf.best_epoch}}

    def apply(self, ctx: MethodContext, target: tuple[str, ...], seed: int) -> MethodOutput:
        clf = self._classifiers[seed]
        res = edit_policy(ctx.base, ctx.extractor, clf.classifier, ctx.data, target, ctx.spec.edit, seed=seed)
        return MethodOutput(res.policy, {"best_step": res.best_step, "best_val_loss": res.best_val_loss,
                                         "history": res.history}, res.wall_s)
