#!/usr/bin/env bash
# Regenerate every Push-T row of docs/results.md (hours on 2 CPU cores), then rewrite the tables.
# The MoRE row of the comparison is the push_t_demos run (same seeds), so compare runs only the baselines.
# Filtered retrains use 12000 steps: the base recipe's 24000 steps x 128 over 300 demos is 12000 over 150.
# Each command is independent and writes its record (--record NAME) to results/records/, which the tables
# read; rerun a single one (with --overwrite-record) to refresh one row. Filtered retrains can run in parallel.
set -euo pipefail
cd "$(dirname "$0")/.."
M=.venv/bin/more
SEEDS="eval.training_seeds=[0,1,2]"
G5="edit.gamma=0.005"   # the paper's setting (the spec's default is 0.02)
P="publish.enabled=false"
$M apply specs/push_t.yaml name=push_t_demos $G5 $SEEDS $P --record push_t_demos
$M apply specs/push_t_rollouts.yaml name=push_t_rollouts3 $SEEDS $P --record push_t_rollouts3
$M apply specs/push_t.yaml name=push_t_retain_only edit.redirect=false $G5 $SEEDS $P --record push_t_retain_only
$M apply specs/push_t.yaml name=push_t_redirect_only edit.retain=false $G5 $SEEDS $P --record push_t_redirect_only
for tau in 0.2 0.7 1.0; do
  $M apply specs/push_t.yaml name=push_t_tau$tau edit.tau=$tau $G5 $SEEDS $P --record push_t_tau$tau
done
$M apply specs/push_t.yaml name=push_t_gamma0.02 $SEEDS $P --record push_t_gamma0.02
$M compare specs/push_t.yaml name=push_t_compare_cpl $SEEDS --methods cpl --record push_t_compare_cpl
$M compare specs/push_t.yaml name=push_t_compare $SEEDS --methods cpl,dynaguide -o cpl.alpha=1 -o cpl.bc_coeff=0 \
   --record push_t_compare
for m in left right; do
  $M train specs/train/push_t_dp_base.yaml name=push_t_dp_filtered_$m "keep_modes=[$m]" "targets=[[$m]]" training.steps=12000 \
     publish.name=push_t/dp-filtered-$m publish.enabled=false --record push_t_dp_filtered_$m
done
.venv/bin/python benchmarks/bench_edit.py specs/push_t.yaml left push_t
.venv/bin/python scripts/results_table.py
