# MoRE on Push-Pillars (ManiSkill3) with Diffusion Policy: four routes past three pillars (L, LG, RG, R).
# Every single target (4 -> 1); the multi-target settings are the same spec with another `targets`:
#   more apply specs/push_pillars.yaml                          # 4 -> 1, all four targets
#   more apply specs/push_pillars.yaml "targets={size: 2}" name=push_pillars_4to2   # 4 -> 2, all six pairs
#   more apply specs/push_pillars.yaml "targets={size: 3}" name=push_pillars_4to3   # 4 -> 3, all four triples
name: push_pillars
description: Push-Pillars, Diffusion Policy, 4 -> 1, editing from the 120 demonstrations
zoo: zoo
modes: [L, LG, RG, R]
task:
  name: push_pillars
policy:
  backbone: diffusion_policy
  checkpoint: zoo:push_pillars/dp-base@1
features:
  name: dp_action_reconstruction
labeler:
  name: annotation
data:
  source: demos
  dataset: datasets/push_pillars/demos
  generate: {per_mode: {L: 30, LG: 30, RG: 30, R: 30}, seed: 0}
targets: {size: 1}
edit:
  gamma: 0.002
  tau: 0.5
  steps: 300
eval:
  seeds: 50
  robustness:               # the same policies from wider starts (still inside the demonstrations' range)
    split: eval_wide         # as many starts as eval.seeds, from reset seed 300000
publish:
  name: "push_pillars/dp-{method}-{target}"
output_dir: runs/${name}
