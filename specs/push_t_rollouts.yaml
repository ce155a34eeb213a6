# MoRE on Push-T without the original demonstrations: the editing data are 100 closed-loop rollouts of the base
# policy itself, labeled by the task's geometry rule (the paper's Table 3 setting, "Rollout 47L + 53R").
#   more apply specs/push_t_rollouts.yaml
name: push_t_rollouts
description: Push-T, Diffusion Policy, 2 -> 1, editing from 100 labeled rollouts of the base policy
zoo: zoo
modes: [left, right]
task:
  name: push_t
policy:
  backbone: diffusion_policy
  checkpoint: zoo:push_t/dp-base@2
features:
  name: dp_action_reconstruction
labeler:
  name: geometry            # rollouts have no annotation: the geometry rule labels them
data:
  source: rollouts
  count: 100
  seed_start: 200000        # disjoint from the evaluation seeds (100000+)
  split: eval
  only_successful: true
targets: [[left], [right]]
edit:
  gamma: 0.005
  tau: 0.5
  steps: 300
eval:
  seeds: 50
  training_seeds: [0]
  robustness:               # the same policies from wider starts (still inside the demonstrations' range)
    split: eval_wide         # as many starts as eval.seeds, from reset seed 300000
publish:
  name: "push_t/dp-{method}-rollouts-{target}"
output_dir: runs/${name}
