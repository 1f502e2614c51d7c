#!/usr/bin/env bash
# Set up (idempotent), then run the test suite.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
# A worker per core, at most 4 (pytest-xdist); tests that share one costly run are grouped
# onto one worker (xdist_group). The quick tier for the edit loop: add -m "not slow".
exec "${PYTHON:-python3}" -m pytest -q -n auto --maxprocesses 4 --dist loadgroup tests "$@"
