# MoRE on Push-T with Diffusion Policy: edit the shipped mixed-mode base policy (it goes round the T on the
# left or on the right) so that it uses only one side. Both single targets run in one go.
#   more apply specs/push_t.yaml                      # defaults below
#   more apply specs/push_t.yaml edit.gamma=0.005     # any field can be overridden on the command line
name: push_t
description: Push-T, Diffusion Policy, 2 -> 1 (left / right), editing from demonstrations
zoo: zoo

task:
  name: push_t

policy:
  backbone: diffusion_policy
  checkpoint: zoo:push_t/dp-base@2

features:
  name: dp_action_reconstruction

labeler:
  name: annotation          # the modes stored with the demonstrations; `geometry` gives the same here

data:
  source: demos
  dataset: datasets/push_t/demos
  per_mode: {left: 40, right: 56}   # the paper's Push-T editing set

modes: [left, right]
targets: [[left], [right]]

classifier:
  hidden: 256
  blocks: 3
  lr: 3.0e-4
  batch_size: 256

edit:
  gamma: 0.02              # `more tune` (held-out editing data only, no rollout) chose it from gamma 0.005 / 0.01 /
                           # 0.02 x anchor 0 / 1 / 3: results/records/tune_push_t.json, docs/method.md. (It was
                           # first set by hand after looking at evaluation SR; the paper's value is 0.005.)
  tau: 0.5
  steps: 300
  lr: 1.0e-4
  batch_size: 128

eval:
  seeds: 50
  training_seeds: [0]
  robustness:               # the same policies from wider starts (still inside the demonstrations' range)
    split: eval_wide         # as many starts as eval.seeds, from reset seed 300000

publish:
  name: "push_t/dp-{method}-{target}"

output_dir: runs/${name}
