#!/usr/bin/env bash
# Regenerate the small records behind README.md, docs/zoo.md, the labeler table and the benchmark pages (about an
# hour on 2 CPU cores), then rewrite every generated block. Each command refuses to replace an existing record or
# zoo evaluation; pass --overwrite-record to a `more` command (or delete the record) to redo one.
set -euo pipefail
cd "$(dirname "$0")/.."
M=.venv/bin/more
# README.md: the first quick-start command (the knife-handover edit), without publishing
$M apply specs/knife_handover.yaml publish.enabled=false --record readme_knife_handover
# docs/zoo.md: every shipped entry on its task's evaluation split (and Push-T's wider one)
for ref in knife_handover/pi05-base@1 knife_handover/pi05-more-handle_first@1 push_wall/dp-base@1 \
           push_pillars/dp-base@1 push_t/dp-base@1 push_t/dp-base@2; do
  $M zoo evaluate $ref --record "zoo_$(echo ${ref%@*} | tr / _)_v${ref#*@}"
done
for v in 1 2; do
  $M zoo evaluate push_t/dp-base@$v --split eval_wide --record zoo_push_t_dp-base_v${v}_eval_wide
done
# docs/results.md, learned labeler: one record per task with a dataset on disk
.venv/bin/python scripts/labeler_agreement.py
# benchmarks/results
bash benchmarks/run_all.sh
.venv/bin/python scripts/results_table.py
