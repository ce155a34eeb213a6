# The shipped Push-T base policy: a Diffusion Policy trained on demonstrations of both modes (mixed-mode).
#   more train specs/train/push_t_dp_base.yaml
# The filtered-retrain reference for one target is the same recipe on that mode only:
#   more train specs/train/push_t_dp_base.yaml name=push_t_dp_filtered_left keep_modes=[left] \
#       publish.name=push_t/dp-filtered-left
name: push_t_dp_base
description: Diffusion Policy on 150 left + 150 right scripted Push-T demonstrations
zoo: zoo
task:
  name: push_t
backbone:
  name: diffusion_policy
  config:
    down_dims: [48, 96, 192]
dataset: datasets/push_t/demos
labeler:
  name: annotation
training:
  steps: 24000
  batch_size: 128
  lr: 5.0e-4
  checkpoint_every: 1000
seed: 0
eval:
  seeds: 50
publish:
  name: push_t/dp-base
state_dir: runs/train/${name}/state
output_dir: runs/train/${name}
