"""The API reference (docs/api, Sphinx) builds from the docstrings with no warning, documents
every name of ``vsao_torch.__all__`` and documents each function and class once.

One real build, in a subprocess, with warnings as errors: what a docstring's RST gets wrong
(an unescaped ``*``, a list without its blank line, ``|x|`` read as a substitution) fails here.
"""
from __future__ import annotations

import importlib
import os
import re
import subprocess
import sys
import time
import zlib
from pathlib import Path

import pytest

import vsao_torch

pytest.importorskip("sphinx", reason="sphinx is not installed: pip install -e '.[docs]' (the test extras bring it)")

ROOT = Path(__file__).resolve().parents[1]
#: The build takes about 10 s of CPU; the limit only stops a hung build.
BUILD_TIMEOUT_S = 300


def read_inventory(path: Path) -> dict[str, str]:
    """objects.inv (version 2: four header lines, then zlib) as {python object name: its URI}."""
    data = path.read_bytes()
    start = 0
    for _ in range(4):
        start = data.index(b"\n", start) + 1
    entries = {}
    for line in zlib.decompress(data[start:]).decode().splitlines():
        m = re.match(r"(\S+)\s+py:(\w+)\s+-?\d+\s+(\S+)", line)
        if m and m.group(2) != "module":
            name, uri = m.group(1), m.group(3)
            entries[name] = uri[:-1] + name if uri.endswith("$") else uri
    return entries


def resolve(dotted: str):
    """The object a documented name stands for: the longest importable module prefix, then attributes."""
    parts = dotted.split(".")
    for i in range(len(parts), 0, -1):
        try:
            obj = importlib.import_module(".".join(parts[:i]))
        except ImportError:
            continue
        for part in parts[i:]:
            obj = getattr(obj, part)
        return obj
    raise ImportError(dotted)


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    out = tmp_path_factory.mktemp("api")
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]))
    t0 = time.perf_counter()
    run = subprocess.run([sys.executable, "-m", "sphinx", "-W", "--keep-going", "-E", "-q", "-j", "1", "-b", "html",
                          "-d", str(out / "doctrees"), str(ROOT / "docs" / "api"), str(out / "html")],
                         capture_output=True, text=True, timeout=BUILD_TIMEOUT_S, env=env, cwd=out)
    print(f"API reference built in {time.perf_counter() - t0:.1f} s")
    return run, out / "html"


def test_builds_with_no_warning(built):
    run, html = built
    assert run.returncode == 0 and "WARNING" not in run.stderr and "ERROR" not in run.stderr, run.stderr[-4000:]
    assert (html / "index.html").is_file() and (html / "objects.inv").is_file()


def test_every_public_name_is_documented_and_linked(built):
    run, html = built
    assert run.returncode == 0, run.stderr[-4000:]
    documented = read_inventory(html / "objects.inv")
    flat = (html / "flat.html").read_text(encoding="utf-8")
    missing = []
    for name in vsao_torch.__all__:
        obj = getattr(vsao_torch, name)
        entries = [d for d in documented if d.rpartition(".")[2] == name and resolve(d) is obj]
        # the flat page's table links each name to its one entry on its module's page
        if not entries or not any(f'href="{documented[d]}"' in flat for d in entries):
            missing.append(name)
    assert not missing, f"vsao_torch.__all__ names without an entry linked from flat.html: {missing}"


def test_each_function_and_class_documented_once(built):
    """Re-exports (``vsao_torch.voxel_ao`` is ``vsao_torch.methods.vsao.voxel_ao``) are
    documented where they are defined only: one description per object."""
    run, html = built
    assert run.returncode == 0, run.stderr[-4000:]
    seen = {}
    for name in read_inventory(html / "objects.inv"):
        try:
            obj = resolve(name)
        except AttributeError:  # a dataclass field without a default: no class attribute
            continue
        if callable(obj) and hasattr(obj, "__qualname__"):
            seen.setdefault(id(obj), []).append(name)
    twice = [names for names in seen.values() if len(names) > 1]
    assert not twice, f"documented under more than one name: {twice}"


def _text(html_file: Path) -> str:
    """A page's text, tags dropped, whitespace collapsed."""
    import html as html_lib

    page = re.sub(r"<[^>]+>", " ", html_file.read_text(encoding="utf-8"))
    return re.sub(r"\s+", " ", html_lib.unescape(page))


def test_docstrings_render_whole(built):
    """What conf.py changes in napoleon's reading shows on the page: a constant's ``#:`` comment
    whose first line has a colon keeps its words (not read as "type: text"), each name of a
    shared Args entry ("radius, **kwargs:") is a parameter, ``**kwargs`` not read as bold, and
    the Shape and Math sections are headings."""
    run, html = built
    assert run.returncode == 0, run.stderr[-4000:]
    kernels = _text(html / "kernels.html")
    assert "What serves CPU tensors:" in kernels, "BACKEND's comment lost its first words"
    dataset = _text(html / "dataset.html")
    assert "**kwargs – the arguments of AddAO" in dataset
    # "Shape:" (kornia's section) is a heading over the text as written, not an argument list
    methods = (html / "methods.html").read_text(encoding="utf-8")
    assert '<p class="rubric">Shape</p>' in methods and '<p class="rubric">Math</p>' in methods
