#!/usr/bin/env bash
# Idempotent set-up: torch==2.13.0 if no torch is installed, then this
# package with its test extras, into the `python3` on PATH (activate a venv
# first to keep it there), then headless GL (scripts/setup_gl.sh: probed
# first; Debian packages installed where root allows). Safe to run again;
# does nothing that is already done.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}

# pip, quiet: its full output only if it fails; this machine's index warnings dropped.
pip_install() {
  local log; log=$(mktemp)
  if ! "$PY" -m pip install -q "$@" >"$log" 2>&1; then
    cat "$log" >&2; rm -f "$log"; return 1
  fi
  grep -v -e "^WARNING: Location" -e "Running pip as the 'root' user" "$log" >&2 || true
  rm -f "$log"
}

# 1. torch: accept any installed torch; otherwise the CPU build, pinned, so pip
#    never resolves a bare `torch` to a CUDA build of several GB.
if ! "$PY" -c "import torch" 2>/dev/null; then
  echo "setup: installing torch==2.13.0" >&2
  pip_install torch==2.13.0
fi

# 2. pyrender: we use the fork `pyrender-maintained`, which installs the same
#    `pyrender` package folder as upstream `pyrender`. Two distributions owning
#    one folder break each other on upgrade or uninstall, so upstream goes first.
if "$PY" -m pip show -q pyrender >/dev/null 2>&1; then
  echo "setup: replacing upstream 'pyrender' with 'pyrender-maintained' (same import name; see docs/install.md)" >&2
  "$PY" -m pip uninstall -y -q pyrender
  # if the fork was there too, upstream's uninstall took the shared files with it
  pip_install --force-reinstall --no-deps pyrender-maintained==1.0.1
fi

# 3. The package and its test extras (editable, so the checkout is what runs).
pip_install -e ".[test]"
"$PY" -c "import vsao_torch, embreex, trimesh" || { echo "setup: install failed" >&2; exit 1; }  # pyrender: the GL probe below

# 4. Headless OpenGL: probed with the package's own probe, so it comes after it
#    (scripts/setup_gl.sh: installs what is missing where it can, never fatal).
bash scripts/setup_gl.sh
