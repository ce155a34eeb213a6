# MoRE on Push-Wall (ManiSkill3) with Diffusion Policy: 2 -> 1, left or right round the wall.
#   more apply specs/push_wall.yaml
name: push_wall
description: Push-Wall, Diffusion Policy, 2 -> 1 (left / right), editing from the 60 demonstrations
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
  name: annotation
data:
  source: demos
  dataset: datasets/push_wall/demos
  generate: {per_mode: {left: 30, right: 30}, seed: 0}
targets: [[left], [right]]
edit:
  gamma: 0.002          # the paper's Push-Wall setting
  tau: 0.5
  steps: 300
eval:
  seeds: 50
  robustness:               # the same policies from wider starts (still inside the demonstrations' range)
    split: eval_wide         # as many starts as eval.seeds, from reset seed 300000
publish:
  name: "push_wall/dp-{method}-{target}"
output_dir: runs/${name}
