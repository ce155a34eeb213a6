# Push-Pillars base policy: Diffusion Policy (state observations) on 30 scripted pushes per route (L, LG, RG, R).
#   more demos push_pillars --per-mode L=30 --per-mode LG=30 --per-mode RG=30 --per-mode R=30 --seed 0 --out datasets/push_pillars/demos
#   more train specs/train/push_pillars_dp_base.yaml
name: push_pillars_dp_base
description: Diffusion Policy on 120 Push-Pillars demonstrations (ManiSkill3, CPU simulation)
zoo: zoo
task:
  name: push_pillars
backbone:
  name: diffusion_policy
  config:
    down_dims: [48, 96, 192]
dataset: datasets/push_pillars/demos
labeler:
  name: annotation
training:
  steps: 16000
  batch_size: 128
  lr: 5.0e-4
  checkpoint_every: 1000
seed: 0
eval:
  seeds: 50
publish:
  name: push_pillars/dp-base
state_dir: runs/train/${name}/state
output_dir: runs/train/${name}
