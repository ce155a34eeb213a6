#!/usr/bin/env bash
# Regenerate every committed benchmark result (run on an otherwise idle machine).
set -euo pipefail
cd "$(dirname "$0")/.."
.venv/bin/python benchmarks/bench_edit.py specs/push_t.yaml left push_t
.venv/bin/python benchmarks/bench_edit.py specs/knife_handover.yaml handle_first knife_handover
.venv/bin/python benchmarks/bench_distributed_eval.py --overwrite
