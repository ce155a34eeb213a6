#!/usr/bin/env bash
# Set up a virtual environment with more and its built-in plugins (CPU build of PyTorch).
# Idempotent: a second run only checks that everything is installed.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}
if [ ! -x .venv/bin/python ]; then
  "$PY" -m venv .venv
fi
. .venv/bin/activate
stamp=.venv/.more-installed
want=$(cat pyproject.toml constraints/cpu.txt examples/more-mlp-policy/pyproject.toml 2>/dev/null | sha256sum | cut -d' ' -f1)
if [ ! -f "$stamp" ] || [ "$(cat "$stamp")" != "$want" ]; then
  python -m pip install -q --upgrade pip
  # the constraints file pins the CPU build of torch that lies on these machines
  python -m pip install -q -c constraints/cpu.txt -e ".[test]"
  echo "$want" > "$stamp"
fi
# Mesa's software Vulkan driver (lavapipe) for ManiSkill3 rendering, unpacked into .lavapipe/ (no system changes);
# without it only the rendering tests skip
bash scripts/setup_lavapipe.sh >/dev/null || echo "lavapipe unavailable: ManiSkill rendering tests will skip" >&2
