#!/usr/bin/env bash
# Regenerate every Push-T row of docs/results.md (hours on 2 CPU cores), then rewrite the tables.
# The cells (their records, overrides and serial commands) are sweeps/push_t.yaml: `more sweep` runs them as Ray
# tasks, writes each record (results/records/NAME.json) as its cell finishes and skips a cell whose record is there;
# extra arguments go to `more sweep` (e.g. --workers 2, --only push_t_tau0.2, --overwrite-record, --dry-run).
set -euo pipefail
cd "$(dirname "$0")/.."
.venv/bin/more sweep sweeps/push_t.yaml "$@"
case " $* " in *" --dry-run "*) exit 0 ;; esac  # only the cells' commands
.venv/bin/python benchmarks/bench_edit.py specs/push_t.yaml left push_t
.venv/bin/python scripts/results_table.py
