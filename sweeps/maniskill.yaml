# The Push-Wall and Push-Pillars rows of docs/results.md (hours on 2 CPU cores): `more sweep sweeps/maniskill.yaml`,
# then `python scripts/results_table.py` (scripts/results_maniskill.sh runs both). Each cell writes its record to
# results/records/NAME.json; `--dry-run` prints each cell's serial command. ManiSkill evaluations step their
# environments in worker processes (MORE_EVAL_WORKERS=1 keeps them in-process).
# Filtered retrains keep the base recipe's epochs: 16000 steps x 128 over 60 (Push-Wall) or 120 (Push-Pillars)
# demonstrations is 8000 over one side's 30, 4000 over one route's 30.
description: Push-Wall and Push-Pillars rows of docs/results.md
cells:
  - kind: apply
    spec: specs/push_wall.yaml
    record: push_wall_demos
    overrides: [&seeds "eval.training_seeds=[0,1,2]", &nopub publish.enabled=false]
  # more tune's gamma (results/records/tune_push_wall_gamma_initial.json: --score initial over 0.002 / 0.005 / 0.01 /
  # 0.02) from the standard and the wider starts
  - kind: apply
    spec: specs/push_wall.yaml
    record: push_wall_tuned
    overrides: [edit.gamma=0.01, *seeds, *nopub, runtime.threads=1]
  - kind: apply
    spec: specs/push_pillars.yaml
    record: push_pillars_4to1
    overrides: [*seeds, *nopub]
  - kind: apply
    spec: specs/push_pillars.yaml
    record: push_pillars_4to{targets.size}
    grid: {targets.size: [2, 3]}
    overrides: [*nopub]
  - kind: train
    spec: specs/train/push_wall_dp_base.yaml
    record: push_wall_dp_filtered_{keep_modes}
    grid: {keep_modes: [[left], [right]]}
    overrides: ["targets=[[{keep_modes}]]", training.steps=8000, *nopub]
  - kind: train
    spec: specs/train/push_pillars_dp_base.yaml
    record: push_pillars_dp_filtered_{keep_modes}
    grid: {keep_modes: [[L], [LG], [RG], [R]]}
    overrides: ["targets=[[{keep_modes}]]", training.steps=4000, *nopub]
  - kind: compare
    spec: specs/push_wall.yaml
    record: push_wall_compare
    overrides: [*seeds]
    methods: [cpl, dynaguide]
  - kind: compare
    spec: specs/push_pillars.yaml
    record: push_pillars_compare  # 1 training seed
    methods: [cpl, dynaguide]
  # the `more tune` records on Push-Wall (docs/method.md): the interpolation factor and gamma, scored at the
  # held-out initial states
  - kind: tune
    spec: specs/push_wall.yaml
    record: tune_push_wall_interp_initial
    candidates: ["edit.interpolate=0.25,0.5,0.75,1.0"]
    score: initial
  - kind: tune
    spec: specs/push_wall.yaml
    record: tune_push_wall_gamma_initial
    candidates: ["edit.gamma=0.002,0.005,0.01,0.02"]
    score: initial
    overrides: [runtime.threads=1]
  - kind: tune
    spec: specs/push_pillars.yaml
    record: tune_push_pillars_gamma_initial
    candidates: ["edit.gamma=0.002,0.005,0.01,0.02"]
    score: initial
    overrides: [runtime.threads=1]
