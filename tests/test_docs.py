"""The docs as a newcomer meets them.

- Every ```python block of README.md and docs/**/*.md runs verbatim, as its
  own script in a fresh interpreter, from an empty folder outside the
  checkout (one case per block, id ``file:line``): a block that only works
  with names from an earlier block, or from the checkout's folder, fails.
  Snippets that cannot run as written (placeholders, long jobs) belong in
  ```bash or ```text blocks, which are not run.
- Every relative link of those pages resolves to a file inside the
  repository (and a ``#fragment`` to a heading of the page it names); no
  link leaves it: no http(s) link, none to ``../shared``; docs/index.md
  links every page of docs/.
- README.md stays short enough to read (at most README_MAX_LINES lines).
- docs/conventions.md is the package's ``CONVENTIONS.md`` (the wheel ships
  it) and its camera.json example is a camera the package reads.
"""
import glob
import importlib.resources
import json
import os
import re
import subprocess
import sys

import pytest

REPO = os.path.dirname(os.path.dirname(os.path.realpath(__file__)))
#: The issue's limit: the README is the way in, the rest is in docs/.
README_MAX_LINES = 300
#: Per block. Each block is meant to run in a few seconds at its tiny sizes;
#: the margin covers a loaded 2-core machine and numba compiling the kernels
#: on a fresh install's first call.
BLOCK_TIMEOUT_S = 180

FENCE = re.compile(r"^(```+|~~~+)[ \t]*([\w+-]*)[^\n]*\n(.*?)^\1[ \t]*$", re.M | re.S)
INLINE_CODE = re.compile(r"(`+)(?:(?!\1).)+?\1", re.S)
# [text](target "title") and ![alt](target); the text may hold one level of brackets
INLINE_LINK = re.compile(r"!?\[(?:[^\[\]]|\[[^\[\]]*\])*\]\(\s*<?([^)\s>]*)>?(?:\s+\"[^\"]*\")?\s*\)")
REFERENCE_LINK = re.compile(r"^ {0,3}\[[^\]]+\]:\s*<?(\S+?)>?(?:\s.*)?$", re.M)
BARE_URL = re.compile(r"(?<![\w/])(?:https?|ftp)://\S+|<https?://[^>]+>", re.I)
HTML_LINK = re.compile(r"""<(?:a|img)\b[^>]*\b(?:href|src)\s*=\s*["']([^"']+)["']""", re.I)


def doc_files():
    """README.md and every page under docs/, repository-relative (docs/_build, a build output, left out)."""
    pages = glob.glob(os.path.join(REPO, "docs", "**", "*.md"), recursive=True)
    pages = [os.path.relpath(p, REPO) for p in pages]
    return ["README.md", *sorted(p for p in pages if not p.startswith(os.path.join("docs", "_build")))]


def _read(rel):
    with open(os.path.join(REPO, rel), encoding="utf-8") as f:
        return f.read()


def fenced_blocks(text):
    """(language, first line of the code (1-based), code) of every fenced block."""
    return [(m.group(2).lower(), text.count("\n", 0, m.start(3)) + 1, m.group(3)) for m in FENCE.finditer(text)]


def python_blocks():
    return [pytest.param(rel, code, id=f"{rel}:{line}")
            for rel in doc_files() for lang, line, code in fenced_blocks(_read(rel)) if lang in ("python", "py")]


def prose(text):
    """The text with fenced blocks and inline code blanked (line numbers kept): links live only here."""
    text = FENCE.sub(lambda m: "\n" * m.group(0).count("\n"), text)
    return INLINE_CODE.sub(lambda m: " " * len(m.group(0)), text)


def links(text):
    """(line, target) of every link of the page's prose: inline, reference-style and HTML."""
    body = prose(text)
    found = []
    for pattern in (INLINE_LINK, REFERENCE_LINK, HTML_LINK):
        for m in pattern.finditer(body):
            found.append((body.count("\n", 0, m.start()) + 1, m.group(1)))
    return found


def github_anchors(text):
    """The fragments GitHub gives the page's headings: lower case, punctuation dropped, spaces to hyphens,
    a repeated heading suffixed -1, -2, ..."""
    anchors, seen = set(), {}
    headings = FENCE.sub(lambda m: "\n" * m.group(0).count("\n"), text)  # a "# comment" in a block is none
    for m in re.finditer(r"^ {0,3}#{1,6}[ \t]+(.*?)[ \t#]*$", headings, re.M):
        slug = re.sub(r"[^\w\- ]", "", m.group(1).strip().lower()).replace(" ", "-")
        n = seen.get(slug, 0)
        seen[slug] = n + 1
        anchors.add(slug if n == 0 else f"{slug}-{n}")
    return anchors


@pytest.mark.parametrize("rel, code", python_blocks())
def test_python_block_runs_verbatim(rel, code, tmp_path):
    """The block, saved as a script and run by this interpreter from an empty folder, exits 0.

    The environment is the caller's: PYTHONPATH, when set, is how a worktree
    runs instead of the installed package."""
    script = tmp_path / "block.py"
    script.write_text(code, encoding="utf-8")
    work = tmp_path / "cwd"
    work.mkdir()
    try:
        p = subprocess.run([sys.executable, str(script)], cwd=work, capture_output=True, text=True,
                           timeout=BLOCK_TIMEOUT_S)
    except subprocess.TimeoutExpired:
        pytest.fail(f"{rel}: the block ran past {BLOCK_TIMEOUT_S} s (make it smaller: tiny images, few rays)")
    assert p.returncode == 0, f"{rel}: the block exited {p.returncode}\n--- stdout\n{p.stdout[-2000:]}\n" \
                              f"--- stderr\n{p.stderr[-4000:]}"


def test_docs_have_python_blocks():
    """The extraction finds the README's quick start (so a changed fence cannot silently run nothing)."""
    assert any(v.id.startswith("README.md:") for v in python_blocks()), "no ```python block found in README.md"


@pytest.mark.parametrize("rel", doc_files())
def test_links_stay_in_the_repository(rel):
    text = _read(rel)
    here = os.path.dirname(os.path.join(REPO, rel))
    bad = [f"line {n}: web address {m.group(0)} (the docs link only files of the repository)"
           for n, line in enumerate(prose(text).split("\n"), 1) for m in BARE_URL.finditer(line)]
    for line, target in links(text):
        where = f"line {line}: ({target})"
        if re.match(r"^[a-z][a-z0-9+.-]*:", target, re.I):  # http:, https:, mailto:, file:, ...
            bad.append(f"{where}: not a repository file")
            continue
        if "shared/" in target.replace("\\", "/"):
            bad.append(f"{where}: the project's shared folder is not in the repository (docs/conventions.md is)")
            continue
        path, _, fragment = target.partition("#")
        full = os.path.realpath(os.path.join(here, path)) if path else os.path.join(REPO, rel)
        if os.path.commonpath([full, REPO]) != REPO:
            bad.append(f"{where}: outside the repository")
        elif not os.path.exists(full):
            bad.append(f"{where}: no such file {os.path.relpath(full, REPO)}")
        elif fragment and full.endswith(".md") and fragment not in github_anchors(open(full, encoding="utf-8").read()):
            bad.append(f"{where}: no heading #{fragment} in {os.path.relpath(full, REPO)}")
    assert not bad, f"{rel}:\n" + "\n".join(bad)


def test_index_lists_every_page():
    """docs/index.md links every page of docs/ (a new page is found from the index)."""
    index = os.path.join(REPO, "docs", "index.md")
    listed = {os.path.realpath(os.path.join(REPO, "docs", t.partition("#")[0])) for _, t in links(_read(index))}
    pages = {os.path.realpath(p) for p in glob.glob(os.path.join(REPO, "docs", "*.md"))} - {index}
    assert not pages - listed, f"docs/index.md lacks {sorted(os.path.relpath(p, REPO) for p in pages - listed)}"


def test_readme_is_short():
    n = _read("README.md").count("\n")
    assert n <= README_MAX_LINES, f"README.md has {n} lines; at most {README_MAX_LINES} (the rest goes to docs/)"


def test_link_checker_on_known_pages():
    """The checker's own parts on a page made for them: what it must find, and what it must leave alone."""
    page = ("# Top\n## A `code` heading!\n## Top\n"
            "[a](docs/x.md#y) ![i](p.png \"t\") [b [c]](z.md) `[not](a-link.md)` https://e.org/x\n"
            "```bash\n[no](code.md) https://download.example/x\n```\n[r]: ../ref.md\n<a href=\"h.md\">h</a>\n")
    assert [t for _, t in links(page)] == ["docs/x.md#y", "p.png", "z.md", "../ref.md", "h.md"]
    assert github_anchors(page) == {"top", "a-code-heading", "top-1"}
    assert [m.group(0) for m in BARE_URL.finditer(prose(page))] == ["https://e.org/x"]
    assert [(lang, line) for lang, line, _ in fenced_blocks(page)] == [("bash", 6)]


def test_conventions_ship_in_the_package():
    """``vsao_torch/CONVENTIONS.md`` (a link, which the wheel and sdist store as a file: package-data) is
    docs/conventions.md, and the package reads it as a resource."""
    page = _read(os.path.join("docs", "conventions.md"))
    assert importlib.resources.files("vsao_torch").joinpath("CONVENTIONS.md").read_text(encoding="utf-8") == page
    assert _read(os.path.join("vsao_torch", "CONVENTIONS.md")) == page
    assert re.search(r'^vsao_torch = \[[^\]]*"CONVENTIONS\.md"', _read("pyproject.toml"), re.M), \
        "CONVENTIONS.md missing from [tool.setuptools.package-data]: the wheel would lack the conventions"


def test_conventions_camera_example_is_a_camera(tmp_path):
    """The camera.json example of docs/conventions.md loads with load_camera and is the built-in
    scene's camera it says it is (to the digits it prints)."""
    import numpy as np

    from vsao_torch import demo_scene, load_camera

    (example,) = [code for lang, _, code in fenced_blocks(_read(os.path.join("docs", "conventions.md")))
                  if lang == "json"]
    path = tmp_path / "camera.json"
    path.write_text(example)
    cam = load_camera(path)
    _, demo = demo_scene(320, 240)
    assert (cam.width, cam.height, cam.znear, cam.zfar) == (demo.width, demo.height, demo.znear, demo.zfar)
    assert np.allclose([cam.fx, cam.fy, cam.cx, cam.cy], [demo.fx, demo.fy, demo.cx, demo.cy], atol=1e-4)
    assert np.allclose(cam.cam_to_world, demo.cam_to_world, atol=1e-6)
    assert set(json.loads(example)) == {"width", "height", "fx", "fy", "cx", "cy", "znear", "zfar", "cam_to_world"}
