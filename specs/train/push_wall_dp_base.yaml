# Push-Wall base policy: Diffusion Policy (state observations) on 30 left + 30 right scripted pushes.
#   more demos push_wall --per-mode left=30 --per-mode right=30 --seed 0 --out datasets/push_wall/demos
#   more train specs/train/push_wall_dp_base.yaml
name: push_wall_dp_base
description: Diffusion Policy on 60 Push-Wall demonstrations (ManiSkill3, CPU simulation)
zoo: zoo
task:
  name: push_wall
backbone:
  name: diffusion_policy
  config:
    down_dims: [48, 96, 192]
dataset: datasets/push_wall/demos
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
  name: push_wall/dp-base
state_dir: runs/train/${name}/state
output_dir: runs/train/${name}
