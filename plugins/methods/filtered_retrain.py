"""The ``filtered_retrain`` reference: a fresh policy of the base policy's architecture, trained from scratch with
the base policy's recipe on the desired-mode demonstrations only.

Not a post-hoc edit (it needs the original demonstrations and a full training run per target); the paper uses it
as the reference row. Which data and recipe: by default the dataset, labeler, architecture and training recipe
recorded in the base checkpoint's zoo provenance (so the only difference from the base is the mode filter);
``dataset`` / ``steps`` override them (e.g. for a quick test).
"""

from __future__ import annotations

import json
import time

from pydantic import BaseModel, ConfigDict, Field

from more_framework.plugin_api import (
    EditMethod,
    MethodContext,
    MethodOutput,
    TrainRecipe,
    default_registry,
    find_path,
    load_episodes,
    make_windows,
    train_policy,
)


class FilteredRetrainOptions(BaseModel):
    """The ``filtered_retrain`` method's options (``method.options`` / ``-o filtered_retrain.KEY=VALUE``)."""

    model_config = ConfigDict(extra="forbid")

    dataset: str | None = Field(default=None, min_length=1, description="demonstrations to filter; default: the "
                                "base policy's training dataset (its zoo provenance)")
    steps: int | None = Field(default=None, ge=1, description="training steps; default: the base policy's recipe")
    labeler: str | None = Field(default=None, min_length=1, description="labeler plugin; default: the base "
                                "policy's training labeler")


class FilteredRetrainMethod(EditMethod):
    """Train from scratch on the desired-mode demonstrations with the base policy's recipe (reference)."""

    name = "filtered_retrain"
    kind = "edited"
    publish_kind = "filtered_retrain"
    options_model = FilteredRetrainOptions

    def __init__(self, **options):
        super().__init__(**options)
        self.dataset, self.steps, self.labeler = self.options.dataset, self.options.steps, self.options.labeler

    def report_section(self, report) -> list[str]:
        """Per training seed and target: the demonstrations kept, the training steps and the final loss."""
        L = ["## Filtered retrain", "", "| training seed | target | demonstrations | steps | final loss | train s |",
             "|---|---|---|---|---|---|"]
        for t in report.targets:
            for ps in t.edited.per_seed:
                e = ps.edit
                loss = e.get("final_loss")
                L.append(f"| {ps.training_seed} | {t.label} | {e.get('demonstrations')} | {e.get('steps')} | "
                         f"{'-' if loss is None else f'{loss:.4f}'} | {e.get('wall_s', 0.0):.0f} |")
        return L + [""]

    def _recipe(self, ctx: MethodContext) -> tuple[dict, dict, str, str]:
        entry = ctx.resolved.base_entry
        prov = entry.provenance if entry is not None else {}
        train_spec = prov.get("spec", {})
        recipe = dict((prov.get("training") or {}).get("recipe") or ctx.backbone.default_training())
        dataset = self.dataset or train_spec.get("dataset")
        if dataset is None:
            raise ValueError("filtered_retrain needs the base policy's training dataset: the base checkpoint has no "
                             "training provenance, so give method.options.dataset")
        labeler = self.labeler or (train_spec.get("labeler") or {}).get("name", "annotation")
        config = json.loads((ctx.resolved.base_path / "config.json").read_text())
        return recipe, config, dataset, labeler

    def apply(self, ctx: MethodContext, target: tuple[str, ...], seed: int) -> MethodOutput:
        t0 = time.time()
        recipe, config, dataset, labeler_name = self._recipe(ctx)
        if self.steps is not None:
            recipe["steps"] = self.steps
            recipe["warmup_steps"] = min(recipe.get("warmup_steps", 0), max(1, self.steps // 10))
        episodes, _ = load_episodes(find_path(dataset))
        labels = default_registry().create("labeler", labeler_name).label(episodes, ctx.task)
        keep = [e for e, m in zip(episodes, labels) if e.success and m in target]
        if not keep:
            raise ValueError(f"no demonstration of {target} in {dataset}")
        obs_shapes = {k: tuple(v.shape[1:]) for k, v in keep[0].observations.items()}
        arch = {k: v for k, v in config.items() if k not in ("obs_dim", "action_dim", "type")}
        policy = ctx.backbone.build(arch, obs_shapes=obs_shapes, action_dim=keep[0].actions.shape[1])
        windows = make_windows(keep, policy.n_obs_steps, policy.horizon)
        policy.fit_normalizers(windows.obs, windows.action)
        summary = train_policy(policy, windows, TrainRecipe.from_dict(recipe), seed=seed,
                               description=f"filtered retrain -> {'+'.join(target)} (seed {seed})")
        return MethodOutput(policy, {"demonstrations": len(keep), "steps": summary["steps"], "dataset": dataset,
                                     "final_loss": summary["log"][-1]["loss"] if summary["log"] else None},
                            time.time() - t0)
