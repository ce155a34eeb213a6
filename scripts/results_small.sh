#!/usr/bin/env bash
# Regenerate the small records behind README.md, docs/zoo.md, the labeler table and the benchmark pages (about an
# hour on 2 CPU cores), then rewrite every generated block.
# The `more` commands (the README's knife-handover edit, without publishing, and `more zoo evaluate` of every shipped
# entry on its task's evaluation split and Push-T's wider one) are the cells of sweeps/small.yaml: `more sweep` skips
# a cell whose record is there and refuses, before any work, an evaluation its entry already holds (evaluations are
# never replaced); extra arguments go to `more sweep` (e.g. --only readme_knife_handover, --dry-run).
set -euo pipefail
cd "$(dirname "$0")/.."
.venv/bin/more sweep sweeps/small.yaml "$@"
case " $* " in *" --dry-run "*) exit 0 ;; esac  # only the cells' commands
# docs/results.md, learned labeler: one record per task with a dataset on disk
.venv/bin/python scripts/labeler_agreement.py
# benchmarks/results
bash benchmarks/run_all.sh
.venv/bin/python scripts/results_table.py
