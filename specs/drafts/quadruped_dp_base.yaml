# The Quadruped base policy: an image Diffusion Policy on 50 left + 50 right scripted navigations (the paper's 100),
# outputting body-frame command chunks for the frozen Go1 gait (zoo:quadruped/go1-gait).
#   more demos quadruped --per-mode left=50 --per-mode right=50 --seed 0 --out datasets/quadruped/demos
#   more train specs/train/quadruped_dp_base.yaml
# The vision encoder is the original Diffusion Policy's (ResNet-18 with GroupNorm and spatial-softmax keypoints),
# trained from scratch with the policy: no pretrained weights can be fetched here (the paper's is pretrained);
# random crops while it trains, the centre crop when deployed and while an edit runs (the encoder is frozen).
name: quadruped_dp_base
description: image Diffusion Policy (ResNet-18 from scratch) on 50 left + 50 right quadruped navigations
zoo: zoo
task:
  name: quadruped
backbone:
  name: diffusion_policy
  config:
    down_dims: [64, 128, 256]
    vision_backbone: resnet18
    spatial_softmax_num_keypoints: 32
    crop_shape: [44, 88]          # random crops of the 48 x 96 image while training (the original code's 84 of 96)
dataset: datasets/quadruped/demos
labeler:
  name: annotation
training:
  steps: 8000
  batch_size: 64
  lr: 3.0e-4
  checkpoint_every: 250
seed: 0
eval:
  seeds: 50
publish:
  name: quadruped/dp-base
state_dir: runs/train/${name}/state
output_dir: runs/train/${name}
