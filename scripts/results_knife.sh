#!/usr/bin/env bash
# Regenerate the knife-handover rows of docs/results.md (hours on 2 CPU cores), then rewrite the tables.
# The cells (their records, overrides and serial commands) are sweeps/knife.yaml: `more sweep` runs them as Ray
# tasks, writes each record (results/records/NAME.json) as its cell finishes and skips a cell whose record is there;
# extra arguments go to `more sweep` (e.g. --workers 2, --only knife_compare, --overwrite-record, --dry-run).
set -euo pipefail
cd "$(dirname "$0")/.."
.venv/bin/more sweep sweeps/knife.yaml "$@"
case " $* " in *" --dry-run "*) exit 0 ;; esac  # only the cells' commands
.venv/bin/python scripts/results_table.py
