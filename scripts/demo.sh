#!/usr/bin/env bash
# Set up (idempotent), then run the main job: `vsao demo` on the built-in scene.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
exec "${PYTHON:-python3}" -m vsao_torch demo "$@"
