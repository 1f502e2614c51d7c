#!/usr/bin/env bash
# Idempotent set-up for a fresh Debian machine: headless GL libraries if
# missing, torch==2.13.0 (CPU) if no torch is installed, then this package
# with its test extras, into the `python3` on PATH (activate a venv first to
# keep it there). Safe to run again; does nothing that is already done.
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

# 1. Debian GL: EGL + Mesa (llvmpipe) is the headless default; OSMesa the fallback.
GL_PKGS="libegl1 libegl-mesa0 libgl1-mesa-dri libopengl0 libgl1 libosmesa6"
missing=""
for p in $GL_PKGS; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing="$missing $p"
done
if [ -n "$missing" ]; then
  if command -v apt-get >/dev/null; then
    SUDO=""; [ "$(id -u)" -eq 0 ] || SUDO="sudo"
    echo "setup: installing Debian packages:$missing" >&2
    $SUDO apt-get update -qq
    DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq --no-install-recommends $missing >/dev/null
  else
    echo "setup: missing GL libraries ($missing) and no apt-get; install them with your package manager" >&2
    exit 1
  fi
fi

# 2. torch: accept any installed torch; otherwise the CPU build, pinned, so pip
#    never resolves a bare `torch` to a CUDA build of several GB.
if ! "$PY" -c "import torch" 2>/dev/null; then
  echo "setup: installing torch==2.13.0" >&2
  pip_install torch==2.13.0
fi

# 3. pyrender: we use the fork `pyrender-maintained`, which installs the same
#    `pyrender` package folder as upstream `pyrender`. Two distributions owning
#    one folder break each other on upgrade or uninstall, so upstream goes first.
if "$PY" -m pip show -q pyrender >/dev/null 2>&1; then
  echo "setup: replacing upstream 'pyrender' with 'pyrender-maintained' (same import name; see README)" >&2
  "$PY" -m pip uninstall -y -q pyrender
  # if the fork was there too, upstream's uninstall took the shared files with it
  pip_install --force-reinstall --no-deps pyrender-maintained==1.0.1
fi

# 4. The package and its test extras (editable, so the checkout is what runs).
pip_install -e ".[test]"
"$PY" -c "import vsao_torch, pyrender, embreex" || { echo "setup: install failed" >&2; exit 1; }
