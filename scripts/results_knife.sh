#!/usr/bin/env bash
# Regenerate the knife-handover rows of docs/results.md (hours on 2 CPU cores), then rewrite the tables.
# Each command is independent and writes its record (--record NAME) to results/records/, which the tables
# read; rerun a single one (with --overwrite-record) to refresh one row. Filtered retrains keep the base recipe's
# epochs: 12000 steps x 32 over 400 demonstrations is 6000 over one mode's 200.
set -euo pipefail
cd "$(dirname "$0")/.."
M=.venv/bin/more
SEEDS="eval.training_seeds=[0,1,2]"
P="publish.enabled=false"
T="targets=[[handle_first],[blade_first]]"
$M apply specs/knife_handover.yaml name=knife_3seeds $SEEDS "$T" $P --record knife_3seeds
$M compare specs/knife_handover.yaml name=knife_compare --methods cpl --record knife_compare
$M compare specs/knife_handover.yaml name=knife_compare_dg3 $SEEDS "$T" --methods dynaguide --record knife_compare_dg3
for m in handle_first blade_first; do
  $M train specs/train/knife_handover_pi05_base.yaml name=knife_handover_pi05_filtered_$m "keep_modes=[$m]" \
     "targets=[[$m]]" training.steps=6000 $P --record knife_handover_pi05_filtered_$m
done
.venv/bin/python scripts/results_table.py
