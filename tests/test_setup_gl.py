"""scripts/setup_gl.sh, the set-up's headless-GL step, run for real: it probes
with the package's own probe, so it needs neither Debian's tools nor root
where GL already opens, and it never stops the set-up."""
import os
import shutil
import subprocess
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SCRIPT = os.path.join(ROOT, "scripts", "setup_gl.sh")


def _run(tmp_path, **env):
    """The script with a PATH that has no dpkg-query and no apt-get (as on Fedora or Arch)."""
    bin_dir = tmp_path / "bin"
    bin_dir.mkdir(exist_ok=True)
    for tool in ("cat", "env"):
        if not (bin_dir / tool).exists():
            os.symlink(shutil.which(tool), bin_dir / tool)
    e = {k: v for k, v in os.environ.items() if k != "PYOPENGL_PLATFORM"}
    e.update({"PATH": str(bin_dir), "PYTHON": sys.executable, **env})
    return subprocess.run([shutil.which("bash"), SCRIPT], capture_output=True, text=True, env=e, timeout=120)


def test_a_machine_without_debian_tools_where_gl_opens(tmp_path):
    p = _run(tmp_path)
    assert p.returncode == 0, p.stderr
    assert "headless OpenGL: egl" in p.stderr or "headless OpenGL: osmesa" in p.stderr
    assert "installing" not in p.stderr


def test_the_platform_a_user_set_is_kept(tmp_path):
    p = _run(tmp_path, PYOPENGL_PLATFORM="osmesa")
    assert p.returncode == 0 and "headless OpenGL: osmesa" in p.stderr


def test_no_platform_says_what_to_install_and_goes_on(tmp_path):
    p = _run(tmp_path, PYTHON="/bin/false")  # a probe that fails, as where no GL library opens
    assert p.returncode == 0
    assert "no headless OpenGL platform opens" in p.stderr
    assert "apt-get install libegl1" in p.stderr and "dnf install mesa-libEGL" in p.stderr
