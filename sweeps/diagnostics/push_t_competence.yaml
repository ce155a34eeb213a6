# Where does the edit's competence go (issue 17)? The Push-T edit toward `left` (the spec's gamma), one training
# seed, evaluated on the spec's evaluation starts and on its wider starts (eval.robustness: eval_wide): the full
# edit, the retain term alone and the full edit with edit.anchor=1, on the paper's editing set (40 + 56 demos) and on
# every demonstration of the
# dataset (150 + 150: more retain data, wider coverage). Diagnostics, not results: docs/method.md reads them.
#   more sweep sweeps/diagnostics/push_t_competence.yaml
description: Push-T competence diagnostics (edit terms x editing-data size)
cells:
  - kind: apply
    spec: specs/push_t.yaml
    record: diag_push_t_full_40_56
    overrides: [&common "targets=[[left]]", publish.enabled=false, eval.record_rerun=false]
  - kind: apply
    spec: specs/push_t.yaml
    record: diag_push_t_retain_only_40_56
    overrides: [*common, publish.enabled=false, eval.record_rerun=false, edit.redirect=false]
  - kind: apply
    spec: specs/push_t.yaml
    record: diag_push_t_full_150_150
    overrides: [*common, publish.enabled=false, eval.record_rerun=false, "data.per_mode={left: 150, right: 150}"]
  - kind: apply
    spec: specs/push_t.yaml
    record: diag_push_t_retain_only_150_150
    overrides: [*common, publish.enabled=false, eval.record_rerun=false, edit.redirect=false,
                "data.per_mode={left: 150, right: 150}"]
  - kind: apply
    spec: specs/push_t.yaml
    record: diag_push_t_full_anchor1_40_56
    overrides: [*common, publish.enabled=false, eval.record_rerun=false, edit.anchor=1.0]
  - kind: apply
    spec: specs/push_t.yaml
    record: diag_push_t_full_anchor1_150_150
    overrides: [*common, publish.enabled=false, eval.record_rerun=false, edit.anchor=1.0,
                "data.per_mode={left: 150, right: 150}"]
