# The `more` commands of scripts/results_small.sh: the README's knife-handover edit and the evaluation of every
# shipped zoo entry (docs/zoo.md), each cell writing the record of its serial command (`--dry-run` prints them).
# A zoo evaluation is added beside its entry and never replaced, so a cell whose record exists is skipped and one
# whose entry already holds that evaluation is refused before any work.
description: README and zoo rows (scripts/results_small.sh)
cells:
  - kind: apply
    spec: specs/knife_handover.yaml
    record: readme_knife_handover
    overrides: [publish.enabled=false]
  - {kind: zoo_evaluate, ref: knife_handover/pi05-base@1, record: zoo_knife_handover_pi05-base_v1}
  - {kind: zoo_evaluate, ref: knife_handover/pi05-more-handle_first@1, record: zoo_knife_handover_pi05-more-handle_first_v1}
  - {kind: zoo_evaluate, ref: push_wall/dp-base@1, record: zoo_push_wall_dp-base_v1}
  - {kind: zoo_evaluate, ref: push_pillars/dp-base@1, record: zoo_push_pillars_dp-base_v1}
  - {kind: zoo_evaluate, ref: push_t/dp-base@2, record: zoo_push_t_dp-base_v2}
  - {kind: zoo_evaluate, ref: push_t/dp-base@2, split: eval_wide, record: zoo_push_t_dp-base_v2_eval_wide}
