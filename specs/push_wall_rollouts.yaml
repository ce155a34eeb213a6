# Push-Wall edited from closed-loop rollouts of the base policy instead of demonstrations: 100 rollouts from
# reset seeds disjoint from the evaluation's, the successful ones labeled by the geometry rule (the side on which
# the cube passed the wall). To label them with the learned labeler instead (10 annotated demonstrations per side):
#   more apply specs/push_wall_rollouts.yaml labeler.name=learned "labeler.options={dataset: datasets/push_wall/demos}"
name: push_wall_rollouts
description: Push-Wall, Diffusion Policy, 2 -> 1, editing from 100 labeled rollouts of the base policy
zoo: zoo
modes: [left, right]
task:
  name: push_wall
policy:
  backbone: diffusion_policy
  checkpoint: zoo:push_wall/dp-base@1
features:
  name: dp_action_reconstruction
labeler:
  name: geometry
data:
  source: rollouts
  count: 100
  seed_start: 200000
  split: eval
  only_successful: true
targets: [[left], [right]]
edit:
  gamma: 0.002
  tau: 0.5
  steps: 300
eval:
  seeds: 50
  training_seeds: [0]
  robustness:               # the same policies from wider starts (still inside the demonstrations' range)
    split: eval_wide         # as many starts as eval.seeds, from reset seed 300000
publish:
  name: "push_wall/dp-{method}-rollouts-{target}"
output_dir: runs/${name}
