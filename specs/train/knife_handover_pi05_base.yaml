# The shipped knife-handover base policy: a small π0.5-architecture VLA (same code as the real 3.3B model, tiny
# widths) trained from scratch on scripted handovers of both modes (mixed-mode: handle-first and blade-first).
#   more train specs/train/knife_handover_pi05_base.yaml
name: knife_handover_pi05_base
description: tiny π0.5 (SigLIP + Gemma prefix, adaRMS action expert) on 200 + 200 knife handovers
zoo: zoo
task:
  name: knife_handover
backbone:
  name: pi05
  config:
    image_keys: [image, wrist_image]
    image_size: 64
    patch_size: 16
    vision_width: 96
    vision_depth: 3
    vision_heads: 4
    vision_mlp_dim: 192
    freeze_vision: true        # frozen during *editing*; trained from scratch here
    vocab_size: 259            # the built-in byte tokenizer (3 specials + 256 bytes)
    tokenizer_max_length: 76
    max_state_dim: null        # write exactly the 6 state bins into the prompt
    width: 128
    depth: 4
    mlp_dim: 256
    num_heads: 4
    num_kv_heads: 1
    head_dim: 32
    expert_width: 64
    expert_depth: 4
    expert_mlp_dim: 128
    expert_num_heads: 4
    expert_num_kv_heads: 1
    expert_head_dim: 32
    chunk_size: 10
    n_action_steps: 5
    max_action_dim: 8
dataset: datasets/knife_handover/demos
labeler:
  name: annotation
training:
  steps: 12000
  batch_size: 32
  lr: 3.0e-4
  warmup_steps: 500
  checkpoint_every: 500
seed: 0
eval:
  seeds: 50
publish:
  name: knife_handover/pi05-base
state_dir: runs/train/${name}/state
output_dir: runs/train/${name}
