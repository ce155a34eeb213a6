# MoRE on the quadruped navigation task: edit the mixed-mode image Diffusion Policy (it walks the Go1 past the pillar
# on the left or on the right) so that it uses one side only. Both single targets run in one go.
#   more apply specs/quadruped.yaml
name: quadruped
description: Quadruped (Go1, MuJoCo), image Diffusion Policy, 2 -> 1 (left / right), editing from the 100 demonstrations
zoo: zoo
modes: [left, right]
task:
  name: quadruped
policy:
  backbone: diffusion_policy
  checkpoint: zoo:quadruped/dp-base@1
features:
  name: dp_action_reconstruction
labeler:
  name: annotation
data:
  source: demos
  dataset: datasets/quadruped/demos
  generate: {per_mode: {left: 50, right: 50}, seed: 0}
targets: [[left], [right]]
edit:
  gamma: 0.005          # the paper's value (fixed before any quadruped result; not tuned on evaluation)
  tau: 0.5
  steps: 300
eval:
  seeds: 50
  robustness:               # the same policies from wider starts (still inside the demonstrations' range)
    split: eval_wide         # as many starts as eval.seeds, from reset seed 300000
publish:
  name: "quadruped/dp-{method}-{target}"
output_dir: runs/${name}
