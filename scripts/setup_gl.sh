#!/usr/bin/env bash
# Headless OpenGL for the G-buffers (pyrender): probe what works, install only
# what is missing and possible, otherwise say what to install and go on.
# Run by scripts/setup.sh after the package is installed (the probe is the
# package's own: vsao_torch.render.select_gl_platform, EGL then OSMesa).
#
# - Debian/Ubuntu with apt-get and root (or sudo without a password): each
#   missing package of EGL + Mesa and of OSMesa installed on its own, so a
#   package a release dropped (recent Mesa removed OSMesa) fails alone.
# - Anywhere else (Fedora, Arch, no root): nothing installed; if no platform
#   opens, the packages to install are printed. Never fatal: everything but
#   rendering works without GL, and rendering then fails with the same list.
set -uo pipefail
PY=${PYTHON:-python3}
EGL_PKGS="libegl1 libegl-mesa0 libgl1-mesa-dri libopengl0 libgl1"
OSMESA_PKGS="libosmesa6"

probe() {  # prints the platform that opens, or fails
  "$PY" -c "from vsao_torch.render import select_gl_platform; print(select_gl_platform())" 2>/dev/null
}

if command -v dpkg-query >/dev/null 2>&1 && command -v apt-get >/dev/null 2>&1; then
  missing=""
  for p in $EGL_PKGS $OSMESA_PKGS; do
    dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing="$missing $p"
  done
  if [ -n "$missing" ]; then
    SUDO=""
    if [ "$(id -u)" -ne 0 ]; then
      if command -v sudo >/dev/null 2>&1 && sudo -n true 2>/dev/null; then SUDO="sudo -n"; else SUDO="none"; fi
    fi
    if [ "$SUDO" = "none" ]; then
      echo "setup: Debian packages missing:$missing (not root, and no password-less sudo: not installed)" >&2
    else
      echo "setup: installing Debian packages:$missing" >&2
      $SUDO apt-get update -qq >/dev/null 2>&1 || echo "setup: apt-get update failed; trying the packages anyway" >&2
      for p in $missing; do
        $SUDO env DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends "$p" >/dev/null 2>&1 \
          || echo "setup: could not install $p (the other packages go on)" >&2
      done
    fi
  fi
fi

if platform=$(probe); then
  echo "setup: headless OpenGL: $platform" >&2
else
  cat >&2 <<EOF
setup: no headless OpenGL platform opens (neither EGL nor OSMesa). Everything but
rendering G-buffers works; to render, install Mesa's EGL (or OSMesa):
  Debian/Ubuntu: apt-get install $EGL_PKGS  (OSMesa: $OSMESA_PKGS)
  Fedora/RHEL:   dnf install mesa-libEGL mesa-dri-drivers  (OSMesa: mesa-libOSMesa)
  Arch:          pacman -S mesa
EOF
fi
exit 0
