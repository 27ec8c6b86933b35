#!/usr/bin/env bash
# Create (or update) the project's virtual environment at .venv and install moisac into it.
# torch is pinned below 2.14 in pyproject.toml, which makes pip take the CPU wheel torch 2.13.0 on
# machines that hold it; a CUDA build of torch installed into .venv beforehand is kept.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}
if [ ! -x .venv/bin/python ]; then
  "$PY" -m venv .venv
fi
stamp=.venv/.moisac-installed
if [ ! -f "$stamp" ] || [ pyproject.toml -nt "$stamp" ]; then
  .venv/bin/python -m pip install -q --upgrade pip >/dev/null 2>&1 || true
  .venv/bin/python -m pip install -q -e '.[test]'
  touch "$stamp"
fi
