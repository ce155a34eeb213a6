# The headline edit: a vision-language-action policy (π0.5 architecture) hands a knife over both handle-first and
# blade-first; MoRE edits it to hand it over handle-first, with no added inference cost.
#   more apply specs/knife_handover.yaml
#   more apply specs/knife_handover.yaml "targets=[[handle_first],[blade_first]]"    # both targets
name: knife_handover
description: knife handover (MuJoCo), π0.5-architecture VLA, 2 -> 1 (handle-first), editing from demonstrations
zoo: zoo
modes: [handle_first, blade_first]
task:
  name: knife_handover
policy:
  backbone: pi05
  checkpoint: zoo:knife_handover/pi05-base@1
  # With the real π0.5 weights, point the backbone at a local checkpoint directory (LeRobot's pi05 layout, or
  # openpi's PyTorch export) and give it the PaliGemma tokenizer and your cameras' observation keys:
  #   checkpoint: /data/checkpoints/pi05_knife_finetuned        # config.json + model.safetensors
  #   options:
  #     tokenizer_path: /data/checkpoints/paligemma_tokenizer.model
  #     overrides: {image_keys: [image, wrist_image]}
features:
  name: vla_prefix_pool       # mean-pooled last-layer PaliGemma prefix state, recomputed under the edited weights
labeler:
  name: annotation            # the modes recorded with the demonstrations (as on a real robot)
data:
  source: demos
  dataset: datasets/knife_handover/edit_demos
  generate:                   # made by the scripted expert if missing (the paper: 40 per mode on the robot)
    per_mode: {handle_first: 40, blade_first: 40}
    seed: 7
targets: [[handle_first]]
classifier:
  feature_draws: 1            # VLA features do not depend on noise: one pass per window
edit:
  gamma: 0.005
  tau: 0.5
  steps: 300
  lr: 3.0e-5
  batch_size: 32
# eval.robustness={split: eval_wide} also evaluates from wider knife positions (docs/tasks/knife_handover.md); off
# here to keep this first command short, on in the results rows (sweeps/knife.yaml)
eval:
  seeds: 50
  training_seeds: [0]
publish:
  name: "knife_handover/pi05-{method}-{target}"
output_dir: runs/${name}
