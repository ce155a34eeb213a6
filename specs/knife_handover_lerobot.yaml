# The knife-handover edit with its editing data read from a LeRobotDataset, as recorded on a real robot with
# LeRobot: the features are mapped to the policy's observation keys by name, the modes come from a column of the
# dataset (or a mapping file: data.modes.mapping), camera frames are decoded as batches read them.
#   more apply specs/knife_handover_lerobot.yaml
# The dataset named here is the 6-episode v3.0 fixture that LeRobot's own writer made (tests/fixtures/lerobot):
# enough to show the path, far too little for a good edit. Point data.root at your own recording (v2.x or v3.0).
name: knife_handover_lerobot
description: knife handover (MuJoCo), π0.5-architecture VLA, 2 -> 1 (handle-first), editing data from a LeRobotDataset
zoo: zoo
modes: [handle_first, blade_first]
task:
  name: knife_handover
policy:
  backbone: pi05
  checkpoint: zoo:knife_handover/pi05-base@1
features:
  name: vla_prefix_pool
labeler:
  name: annotation            # the modes the dataset records (data.modes)
data:
  source: lerobot
  root: tests/fixtures/lerobot/knife_v30/dataset
  features:                   # the policy's observation key: the dataset's feature
    image: observation.images.front
    wrist_image: observation.images.wrist
    state: observation.state
  states: observation.environment_state     # lets the geometry labeler check the recorded modes
  modes:
    column: handover_mode
    values: {"0": handle_first, "1": blade_first}
targets: [[handle_first]]
classifier:
  feature_draws: 1
edit:
  gamma: 0.005
  tau: 0.5
  steps: 300
  lr: 3.0e-5
  batch_size: 32
eval:
  seeds: 50
  training_seeds: [0]
publish:
  name: "knife_handover/pi05-lerobot-{method}-{target}"
output_dir: runs/${name}
