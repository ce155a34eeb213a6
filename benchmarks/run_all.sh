#!/usr/bin/env bash
set -euo pipefail
cd "$(dirname "$0")/.."
# Regenerate every committed benchmark result (run on an otherwise idle machine); replaces the committed results.
.venv/bin/python benchmarks/bench_edit.py specs/push_t.yaml left push_t --overwrite
.venv/bin/python benchmarks/bench_edit.py specs/knife_handover.yaml handle_first knife_handover --overwrite
.venv/bin/python benchmarks/bench_overhead.py specs/push_t.yaml left overhead_push_t --overwrite
.venv/bin/python benchmarks/bench_distributed_eval.py --overwrite
.venv/bin/python benchmarks/bench_frozen_inputs.py frozen_inputs_quadruped --overwrite
