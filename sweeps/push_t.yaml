# Every Push-T row of docs/results.md (hours on 2 CPU cores): `more sweep sweeps/push_t.yaml`, then
# `python scripts/results_table.py` (scripts/results_push_t.sh runs both). Each cell writes its record to
# results/records/NAME.json; `more sweep sweeps/push_t.yaml --dry-run` prints each cell's serial command.
# The MoRE row of the comparison is the push_t_demos run (same seeds), so the compare cells run only baselines.
# Filtered retrains use 12000 steps: the base recipe's 24000 steps x 128 over 300 demos is 12000 over 150.
# edit.gamma=0.005 is the paper's setting (the spec's 0.02 is more tune's choice: results/records/tune_push_t.json).
description: Push-T rows of docs/results.md
cells:
  - kind: apply
    spec: specs/push_t.yaml
    record: push_t_demos
    overrides: [&g5 edit.gamma=0.005, &seeds "eval.training_seeds=[0,1,2]", &nopub publish.enabled=false,
                runtime.threads=1]
  - kind: apply
    spec: specs/push_t_rollouts.yaml
    record: push_t_rollouts3
    overrides: [*seeds, *nopub]
  - kind: apply
    spec: specs/push_t.yaml
    record: push_t_retain_only
    overrides: [edit.redirect=false, *g5, *seeds, *nopub]
  - kind: apply
    spec: specs/push_t.yaml
    record: push_t_redirect_only
    overrides: [edit.retain=false, *g5, *seeds, *nopub]
  - kind: apply
    spec: specs/push_t.yaml
    record: push_t_tau{edit.tau}
    grid: {edit.tau: [0.2, 0.7, 1.0]}
    overrides: [*g5, *seeds, *nopub, runtime.threads=1]
  - kind: apply
    spec: specs/push_t.yaml
    record: push_t_gamma0.02
    overrides: [*seeds, *nopub]
  - kind: apply
    spec: specs/push_t.yaml
    record: push_t_anchor1
    overrides: [edit.anchor=1.0, *seeds, *nopub]
  - kind: apply
    spec: specs/push_t.yaml
    record: push_t_anchor3
    overrides: [edit.anchor=3.0, *seeds, *nopub]
  - kind: apply
    spec: specs/push_t.yaml
    record: push_t_anchor1_rollouts
    overrides: [edit.anchor=1.0, "edit.anchor_rollouts={labeler: geometry}", *seeds, *nopub, runtime.threads=1]
  # issue 17's criterion needs more wider starts than 50 per seed (docs/method.md): 200 each, the spec's edit and
  # more tune's choice of edit.lr x edit.ema (results/records/tune_push_t_lr_ema.json)
  - kind: apply
    spec: specs/push_t.yaml
    record: push_t_wide200
    overrides: [*seeds, &w200 eval.robustness.seeds=200, *nopub, &t1 runtime.threads=1]
  - kind: apply
    spec: specs/push_t.yaml
    record: push_t_ema_wide200
    overrides: [edit.ema=0.999, *seeds, *w200, *nopub, *t1]
  - kind: apply
    spec: specs/push_t.yaml
    record: push_t_redirect50_wide200
    overrides: [edit.redirect_until_step=50, *seeds, *w200, *nopub]
  # the anchor (weight 1, fixed before any run), alone and with the redirect window, from 200 wider starts per seed
  - kind: apply
    spec: specs/push_t.yaml
    record: push_t_anchor1_wide200
    overrides: [edit.anchor=1.0, *seeds, *w200, *nopub, *t1]
  - kind: apply
    spec: specs/push_t.yaml
    record: push_t_anchor1_redirect50_wide200
    overrides: [edit.anchor=1.0, edit.redirect_until_step=50, *seeds, *w200, *nopub, *t1]
  # editing fewer weights: the FiLM projections only (the observation's and diffusion step's way into the UNet)
  - kind: apply
    spec: specs/push_t.yaml
    record: push_t_film_wide200
    overrides: [runtime.trainable=film, *seeds, *w200, *nopub]
  # smaller optimiser steps (the other lr of tune_push_t_lr_ema): whether the drift is the step size
  - kind: apply
    spec: specs/push_t.yaml
    record: push_t_lr3e-5_wide200
    overrides: [edit.lr=3e-5, *seeds, *w200, *nopub]
  # the retain term's data: every demonstration of the dataset (150 per mode) instead of the paper's 40 + 56
  - kind: apply
    spec: specs/push_t.yaml
    record: push_t_all_demos_wide200
    overrides: [data.per_mode.left=150, data.per_mode.right=150, *seeds, *w200, *nopub]
  # the edited weights moved halfway back to the base's (WiSE-FT; factor 0.5 fixed before the run)
  - kind: apply
    spec: specs/push_t.yaml
    record: push_t_interp0.5_wide200
    overrides: [edit.interpolate=0.5, *seeds, *w200, *nopub]
  # ... and the confirmation from 200 wider starts per seed that no run had used (reset seeds from 600000)
  - kind: apply
    spec: specs/push_t.yaml
    record: push_t_interp0.5_fresh200
    overrides: [edit.interpolate=0.5, *seeds, *w200, eval.robustness.seed_start=600000, *nopub, *t1]
  # the factor chosen per edit by the held-out editing loss (the criterion that keeps the step), grid fixed before
  - kind: apply
    spec: specs/push_t.yaml
    record: push_t_interp_auto_wide200
    overrides: ["edit.interpolate=[0.25,0.5,0.75,1.0]", *seeds, *w200, *nopub]
  - kind: compare
    spec: specs/push_t.yaml
    record: push_t_compare_cpl
    overrides: [*seeds]
    methods: [cpl]
  - kind: compare
    spec: specs/push_t.yaml
    record: push_t_compare
    overrides: [*seeds]
    methods: [cpl, dynaguide]
    options: [cpl.alpha=1, cpl.bc_coeff=0]
  - kind: train
    spec: specs/train/push_t_dp_base.yaml
    record: push_t_dp_filtered_{keep_modes}
    grid: {keep_modes: [[left], [right]]}
    overrides: ["targets=[[{keep_modes}]]", training.steps=12000, "publish.name=push_t/dp-filtered-{keep_modes}",
                *nopub]
  # the `more tune` records behind the spec's settings and docs/method.md's tune tables (held-out editing data only)
  - kind: tune
    spec: specs/push_t.yaml
    record: tune_push_t
    candidates: ["edit.gamma=0.005,0.01,0.02", "edit.anchor=0,1,3"]
  - kind: tune
    spec: specs/push_t.yaml
    record: tune_push_t_lr_ema
    candidates: ["edit.lr=1e-4,3e-5", "edit.ema=null,0.999"]
  - kind: tune
    spec: specs/push_t.yaml
    record: tune_push_t_interp
    candidates: ["edit.interpolate=0.25,0.5,0.75,1.0"]
    overrides: [runtime.threads=1]
  - kind: tune
    spec: specs/push_t.yaml
    record: tune_push_t_interp_initial
    candidates: ["edit.interpolate=0.25,0.5,0.75,1.0"]
    score: initial
    overrides: [runtime.threads=1]
