"""The ``more`` method: MoRE, the paper's method (classifier -> gated edit; the classifier is discarded).

Its settings are the spec sections it owns, ``classifier`` and ``edit`` (:mod:`.more_spec`); it takes no
``method.options``.
"""

from __future__ import annotations

from more_framework.plugin_api import (
    EditMethod,
    MethodContext,
    MethodOutput,
    Policy,
    anchor_rollouts,
    console,
    edit_policy,
    fit_mode_classifier,
)

from .more_spec import ClassifierSection, EditSection, MoREOptions


def _has_anchor(policy) -> bool:
    """Whether the policy (or the policy a runtime wrapper holds) overrides ``Policy.anchor_loss``."""
    inner = getattr(policy, "base_model", policy)
    return any(type(p).anchor_loss is not Policy.anchor_loss for p in (policy, inner) if isinstance(p, Policy))


class MoREMethod(EditMethod):
    """MoRE: classifier-guided, source-gated mode redirection distilled into the policy weights."""

    name = "more"
    kind = "edited"
    options_model = MoREOptions
    spec_sections = {"classifier": ClassifierSection, "edit": EditSection}

    def __init__(self, **options):
        super().__init__(**options)
        self._classifiers: dict[int, object] = {}
        self._anchor_data: dict[int, object] = {}

    def spec_problems(self, spec) -> list[str]:
        edit, runtime = getattr(spec, "edit", None), spec.runtime
        if getattr(edit, "interpolate", None) is not None and runtime.dtype != "float32" and runtime.lora is None:
            return [f"edit.interpolate: the interpolated weights would be rounded to runtime.dtype "
                    f"{runtime.dtype!r}, where an edit's change is a few units in the last place, so it would not "
                    "be the factor times the change; use runtime.dtype float32, or runtime.lora (the adapters "
                    "train and interpolate in float32)"]
        return []

    def prepare(self, ctx: MethodContext, seed: int) -> dict:
        edit = ctx.section("edit", EditSection)
        if edit.anchor and not _has_anchor(ctx.base):  # before the classifier is fitted
            raise ValueError(f"edit.anchor={edit.anchor}: the backbone's policy ({type(ctx.base).__name__}) has no "
                             "anchor_loss; use edit.anchor=0 (the paper's objective) or a backbone that has one")
        cfg = ctx.section("classifier", ClassifierSection)
        clf = fit_mode_classifier(ctx.extractor, ctx.base, ctx.data, cfg, seed=seed)
        self._classifiers[seed] = clf
        console.print(f"classifier (seed {seed}): held-out accuracy {100 * clf.val_accuracy:.1f}%")
        out = {"classifier": {"val_accuracy": clf.val_accuracy, "val_loss": clf.val_loss,
                              "train_accuracy": clf.train_accuracy, "best_epoch": clf.best_epoch}}
        if edit.anchor_rollouts is not None:
            ar = edit.anchor_rollouts
            labeler = ctx.resolved.labeler if ar.labeler is None else ctx.registry.create("labeler", ar.labeler)
            a = anchor_rollouts(ctx.task, labeler, ctx.base, ar, list(ctx.data.modes), seed=seed)
            self._anchor_data[seed] = a
            console.print(f"anchor rollouts (seed {seed}): {a.summary['episodes']} kept, "
                          f"{a.summary['train_windows']} + {a.summary['val_windows']} windows")
            out["anchor_rollouts"] = {**a.summary, "fingerprint": a.fingerprint}
        return out

    def apply(self, ctx: MethodContext, target: tuple[str, ...], seed: int) -> MethodOutput:
        clf = self._classifiers[seed]
        cfg = ctx.section("edit", EditSection)
        res = edit_policy(ctx.base, ctx.extractor, clf.classifier, ctx.data, target, cfg, seed=seed,
                          anchor_data=self._anchor_data.get(seed))
        return MethodOutput(res.policy, {"best_step": res.best_step, "best_val_loss": res.best_val_loss,
                                         "steps_run": res.steps_run, "history": res.history,
                                         **({"interpolated": res.interpolated} if res.interpolated else {})},
                            res.wall_s)

    def batch_size(self, spec) -> int:
        """A step holds the retain batch and the redirect batch (``edit.batch_size`` each)."""
        e = getattr(spec, "edit", None) or EditSection()
        return e.batch_size * (int(e.retain) + int(e.redirect))

    def settings(self, spec) -> dict:
        return {name: (getattr(spec, name, None) or model()).model_dump()
                for name, model in self.spec_sections.items()}

    def report_section(self, report) -> list[str]:
        """The edit's settings, and per training seed and target the classifier's held-out accuracy, the edit
        checkpoint kept (best held-out editing loss) and the edit's wall time."""
        e = report.settings.get("edit") or EditSection().model_dump()
        L = ["## Classifier and edit", "",
             f"Edit: gamma={e['gamma']}, tau={e['tau']}, steps={e['steps']}, lr={e['lr']}, retain={e['retain']}, "
             f"redirect={e['redirect']}" + (f", anchor to the base={e['anchor']}" if e.get("anchor") else "")
             + (f" on desired-mode windows of {e['anchor_rollouts']['count']} base rollouts from split "
                f"{e['anchor_rollouts']['split']!r}" if e.get("anchor_rollouts") else "") + ".", "",
             "| training seed | classifier held-out acc | target | best edit step | held-out loss | edit wall s |",
             "|---|---|---|---|---|---|"]
        for t in report.targets:
            for ps in t.edited.per_seed:
                c = report.prepare[str(ps.training_seed)]["classifier"]
                L.append(f"| {ps.training_seed} | {100 * c['val_accuracy']:.1f}% | {t.label} | "
                         f"{ps.edit['best_step']} | {ps.edit['best_val_loss']:.4f} | {ps.edit['wall_s']:.0f} |")
        return L + [""]
