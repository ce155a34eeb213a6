# The knife-handover rows of docs/results.md (hours on 2 CPU cores): `more sweep sweeps/knife.yaml`, then
# `python scripts/results_table.py` (scripts/results_knife.sh runs both). Each cell writes its record to
# results/records/NAME.json; `--dry-run` prints each cell's serial command. Filtered retrains keep the base
# recipe's epochs: 12000 steps x 32 over 400 demonstrations is 6000 over one mode's 200. The cells that would
# generate the missing editing demonstrations wait for the first one that does. The knife spec leaves the wider-start
# evaluation off (it would lengthen the README's first command); these rows turn it on.
description: knife-handover rows of docs/results.md
cells:
  - kind: apply
    spec: specs/knife_handover.yaml
    record: knife_3seeds
    overrides: [&seeds "eval.training_seeds=[0,1,2]", &targets "targets=[[handle_first],[blade_first]]",
                &wide "eval.robustness={split: eval_wide}", &nopub publish.enabled=false]
  # gamma chosen from held-out editing data (the initial states' redirected share), grid fixed before it ran
  - kind: tune
    spec: specs/knife_handover.yaml
    record: tune_knife_gamma_initial
    candidates: ["edit.gamma=0.002,0.005,0.01,0.02"]
    score: initial
  - kind: compare
    spec: specs/knife_handover.yaml
    record: knife_compare
    overrides: [*wide]
    methods: [cpl]
  - kind: compare
    spec: specs/knife_handover.yaml
    record: knife_compare_dg3
    overrides: [*seeds, *targets, *wide]
    methods: [dynaguide]
  - kind: train
    spec: specs/train/knife_handover_pi05_base.yaml
    record: knife_handover_pi05_filtered_{keep_modes}
    grid: {keep_modes: [[handle_first], [blade_first]]}
    overrides: ["targets=[[{keep_modes}]]", training.steps=6000, *nopub]
