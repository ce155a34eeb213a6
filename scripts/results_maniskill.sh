#!/usr/bin/env bash
# Regenerate the Push-Wall and Push-Pillars rows of docs/results.md (hours on 2 CPU cores), then rewrite the tables.
# Each command is independent and writes its record (--record NAME) to results/records/, which the tables
# read; rerun a single one (with --overwrite-record) to refresh one row. ManiSkill evaluations step their
# environments in worker processes (MORE_EVAL_WORKERS=1 keeps them in-process).
# Filtered retrains keep the base recipe's epochs: 16000 steps x 128 over 60 (Push-Wall) or 120 (Push-Pillars)
# demonstrations is 8000 over one side's 30, 4000 over one route's 30.
set -euo pipefail
cd "$(dirname "$0")/.."
M=.venv/bin/more
SEEDS="eval.training_seeds=[0,1,2]"
P="publish.enabled=false"
$M apply specs/push_wall.yaml name=push_wall_demos $SEEDS $P --record push_wall_demos
$M apply specs/push_pillars.yaml name=push_pillars_4to1 $SEEDS $P --record push_pillars_4to1
$M apply specs/push_pillars.yaml name=push_pillars_4to2 'targets={size: 2}' $P --record push_pillars_4to2
$M apply specs/push_pillars.yaml name=push_pillars_4to3 'targets={size: 3}' $P --record push_pillars_4to3
for m in left right; do
  $M train specs/train/push_wall_dp_base.yaml name=push_wall_dp_filtered_$m "keep_modes=[$m]" "targets=[[$m]]" \
     training.steps=8000 $P --record push_wall_dp_filtered_$m
done
for m in L LG RG R; do
  $M train specs/train/push_pillars_dp_base.yaml name=push_pillars_dp_filtered_$m "keep_modes=[$m]" "targets=[[$m]]" \
     training.steps=4000 $P --record push_pillars_dp_filtered_$m
done
$M compare specs/push_wall.yaml name=push_wall_compare $SEEDS --methods cpl,dynaguide --record push_wall_compare
$M compare specs/push_pillars.yaml name=push_pillars_compare --methods cpl,dynaguide --record push_pillars_compare  # 1 training seed
.venv/bin/python scripts/results_table.py
