"""The package as a user installs it: this test BUILDS A WHEEL from the
sources, checks what it holds, installs it into a fresh virtualenv and runs
`vsao render` and `vsao demo` from there, outside the checkout.

No network: the wheel is built without build isolation (this environment's
setuptools) and installed with ``--no-deps --no-index``; the
virtualenv sees this interpreter's packages (torch, pyrender, embreex, ...),
so only vsao_torch itself is new. About 21 s on 2 cores (quiet), nearly all
of it `vsao render` and `vsao demo`: numba compiles the kernels afresh into
the new environment, as on a user's first run.
"""
import os
import re
import shutil
import site
import subprocess
import sys
import venv
import zipfile

import pytest

from vsao_torch import save_camera
from vsao_torch.io import read_ao
from vsao_torch.scenes import pybullet_data_path

REPO = os.path.dirname(os.path.dirname(os.path.realpath(__file__)))
# What the build reads: the metadata, the readme it embeds, the package. A
# copy, because setuptools builds in place and keeps build/lib between
# builds, so a module deleted from the checkout would live on in its wheels.
BUILD_INPUTS = ("pyproject.toml", "setup.py", "README.md", "LICENSE", "vsao_torch")
SHADERS = ("vsao_torch/shaders/normals.vert", "vsao_torch/shaders/normals.frag")
TIMEOUT_S = 300  # per command; a run takes a tenth of it


def _run(cmd, **kw):
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=TIMEOUT_S, **kw)
    assert p.returncode == 0, f"{cmd} exited {p.returncode}\n{p.stdout[-2000:]}\n{p.stderr[-4000:]}"
    return p


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    """(the wheel's path, the build's output)."""
    src = tmp_path_factory.mktemp("src")
    for name in BUILD_INPUTS:
        path = os.path.join(REPO, name)
        if os.path.isdir(path):
            shutil.copytree(path, src / name, ignore=shutil.ignore_patterns("__pycache__"))
        else:
            shutil.copy(path, src / name)
    out = tmp_path_factory.mktemp("wheel")
    # Without isolation pip builds with this environment's setuptools, which
    # must meet [build-system] requires (the [test] extra brings it). -v: the
    # backend's own output, whose warnings test_wheel_metadata_says_what_it_is reads.
    p = _run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "--no-index",
              "-v", str(src), "-w", str(out)])
    (whl,) = out.glob("vsao_torch-*.whl")
    return whl, p.stdout + p.stderr


@pytest.fixture(scope="module")
def wheel(built):
    return built[0]


@pytest.fixture(scope="module")
def env(wheel, tmp_path_factory):
    """(bin folder, site-packages, environment variables) of a fresh virtualenv with the wheel installed."""
    root = tmp_path_factory.mktemp("venv")
    try:
        venv.EnvBuilder(system_site_packages=True, with_pip=False).create(root)
    except Exception as e:  # e.g. a Python built without the venv module's parts
        pytest.skip(f"cannot create a virtualenv here: {e!r}")
    bindir = root / ("Scripts" if os.name == "nt" else "bin")
    py = bindir / ("python.exe" if os.name == "nt" else "python")
    purelib = _run([str(py), "-c", "import sysconfig; print(sysconfig.get_path('purelib'))"]).stdout.strip()
    if sys.prefix != sys.base_prefix:
        # This interpreter is itself a virtualenv, whose packages
        # --system-site-packages does not reach (it gives the base Python's).
        lines = [f"import site, sys; {p!r} in sys.path or site.addsitedir({p!r})\n"
                 for p in site.getsitepackages()]
        with open(os.path.join(purelib, "_parent_site.pth"), "w") as f:
            f.writelines(lines)
    # --ignore-installed: the checkout's own (editable) install, visible
    # through the system site, must neither satisfy nor be touched by this.
    _run([sys.executable, "-m", "pip", "--python", str(py), "install", "-q", "--no-deps", "--no-build-isolation",
          "--no-index", "--ignore-installed", str(wheel)])
    variables = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONHOME", "VIRTUAL_ENV")}
    variables.update(VIRTUAL_ENV=str(root), PATH=os.pathsep.join([str(bindir), os.environ.get("PATH", "")]))
    return bindir, purelib, variables


@pytest.fixture
def outside(tmp_path):
    """A working folder outside the checkout, so no path leads back to it."""
    assert not os.path.abspath(tmp_path).startswith(REPO + os.sep)
    return tmp_path


def test_wheel_holds_shaders_entry_point_and_metadata(wheel):
    with zipfile.ZipFile(wheel) as z:
        names = set(z.namelist())
        info = next(n.split("/")[0] for n in names if n.endswith(".dist-info/METADATA"))
        entry_points = z.read(f"{info}/entry_points.txt").decode()
        metadata = z.read(f"{info}/METADATA").decode()
    assert set(SHADERS) <= names
    assert "vsao_torch/cli.py" in names and "vsao_torch/voxel/__init__.py" in names
    assert "[console_scripts]" in entry_points and "vsao = vsao_torch.cli:main" in entry_points
    requires = [line.split(":", 1)[1].strip() for line in metadata.splitlines() if line.startswith("Requires-Dist:")]
    assert "torch>=2.1" in requires and not any(r.startswith("scipy") for r in requires)
    for extra in ("test", "bench", "dataset"):
        assert f"Provides-Extra: {extra}" in metadata
    assert any(r.startswith("triton") and 'extra == "test"' in r for r in requires)


def test_installed_package_is_the_venvs(env, outside):
    bindir, purelib, variables = env
    py = os.path.join(bindir, "python")
    p = _run([py, "-c", "import vsao_torch, os; print(vsao_torch.__file__); "
                        "print(os.path.isfile(os.path.join(os.path.dirname(vsao_torch.__file__), "
                        "'shaders', 'normals.frag')))"], cwd=outside, env=variables)
    path, has_shader = p.stdout.split()
    assert os.path.realpath(path).startswith(os.path.realpath(purelib) + os.sep), path
    assert not os.path.realpath(path).startswith(REPO + os.sep)
    assert has_shader == "True"


def test_vsao_render_from_the_venv(env, outside, bunny_on_floor):
    bindir, _, variables = env
    _, cam_at = bunny_on_floor
    save_camera(cam_at(64, 48), outside / "camera.json")
    out = outside / "ao.png"
    _run([os.path.join(bindir, "vsao"), "render", pybullet_data_path("bunny.obj"), "--camera", "camera.json",
          "--radius", "0.5", "--preset", "fast", "--out", str(out)], cwd=outside, env=variables)
    ao = read_ao(out)
    assert ao.shape == (48, 64) and (ao >= 0).all() and (ao <= 1).all() and (ao < 1).any()


def test_vsao_demo_from_the_venv(env, outside):
    bindir, _, variables = env
    # the smallest images that still show every method (the demo runs them all, the reference too)
    p = _run([os.path.join(bindir, "vsao"), "demo", "--out", "demo", "--width", "32", "--height", "24",
              "--spp", "4"], cwd=outside, env=variables)
    for f in ("demo.png", "vsao.png", "reference.png"):
        assert (outside / "demo" / f).stat().st_size > 0
    assert "SSIM" in p.stdout


def test_wheel_metadata_says_what_it_is(built):
    """The license (an SPDX expression, with its file in the wheel), the authors and the classifiers,
    built without a warning about any of them (setuptools warns of a license table or classifier)."""
    wheel, log = built
    with zipfile.ZipFile(wheel) as z:
        names = set(z.namelist())
        info = next(n.split("/")[0] for n in names if n.endswith(".dist-info/METADATA"))
        metadata = z.read(f"{info}/METADATA").decode()
        license_text = z.read(f"{info}/licenses/LICENSE").decode()
    fields = [line.split(": ", 1) for line in metadata.split("\n\n", 1)[0].splitlines() if ": " in line]
    assert ["License-Expression", "MIT"] in fields and ["License-File", "LICENSE"] in fields
    assert license_text.startswith("MIT License") and "Copyright (c) 2026 the vsao_torch authors" in license_text
    assert ["Author", "the vsao_torch authors"] in fields
    classifiers = {v for k, v in fields if k == "Classifier"}
    assert {"Development Status :: 3 - Alpha", "Intended Audience :: Science/Research",
            "Programming Language :: Python :: 3", "Topic :: Scientific/Engineering :: Image Processing",
            "Topic :: Multimedia :: Graphics :: 3D Rendering", "Operating System :: POSIX :: Linux"} <= classifiers
    assert not any(c.startswith("License ::") for c in classifiers)  # PEP 639: the expression alone
    warnings = [line for line in log.splitlines() if re.search(r"(?i)warn|deprecat", line) and
                re.search(r"(?i)licen|classifier|project\.urls|metadata", line)]
    assert not warnings, warnings
