# The knife-handover edit as on a real robot: no simulator. The task `recorded` has the modes and nothing else; the
# editing data is a LeRobotDataset recording; the evaluation is offline (open loop) on its held-out episodes, and
# the edited checkpoint is published, ready to deploy and to evaluate on the robot.
#   more apply specs/knife_handover_recorded.yaml
# The dataset named here is the 6-episode fixture that LeRobot's own writer made (tests/fixtures/lerobot): it
# shows the path, it is far too small for a good edit. Point data.root at your own recording.
name: knife_handover_recorded
description: knife handover from a recording (no simulator), π0.5-architecture VLA, 2 -> 1, offline evaluation
zoo: zoo
modes: [handle_first, blade_first]
task:
  name: recorded
  options: {modes: [handle_first, blade_first], name: knife_handover}
policy:
  backbone: pi05
  checkpoint: zoo:knife_handover/pi05-base@1
features:
  name: vla_prefix_pool
labeler:
  name: annotation
data:
  source: lerobot
  root: tests/fixtures/lerobot/knife_v30/dataset
  features:
    image: observation.images.front
    wrist_image: observation.images.wrist
    state: observation.state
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
  mode: offline
  training_seeds: [0]
publish:
  name: "knife_handover/pi05-recorded-{method}-{target}"
output_dir: runs/${name}
