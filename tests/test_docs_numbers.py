"""Numbers written once: every measured figure in README.md and docs/*.md comes from
benchmarks/results through a generated block (scripts/readme_tables.py), so a rerun cannot leave a
stale figure behind.

(a) the generator run on the checked-in results leaves every page as it is (run on a copy);
(b) outside generated blocks and code, no figure has the form of a measurement.
"""
import glob
import importlib.util
import os
import re
import shutil

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
PAGES = [p for p in [os.path.join(ROOT, "README.md")] + sorted(glob.glob(os.path.join(ROOT, "docs", "*.md")))
         if os.path.isfile(p)]


def _generator():
    spec = importlib.util.spec_from_file_location("readme_tables", os.path.join(ROOT, "scripts", "readme_tables.py"))
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


# -- what is not prose: code, generated blocks, comments, link targets ---------------------------------------
# Code blocks in a programming language hold settings, not results, and are left out; a ```text (or
# unlabelled) block is checked like prose, so a table of results cannot hide in one.

CODE_LANGS = {"python", "py", "bash", "sh", "shell", "console", "json", "jsonl", "toml", "yaml", "ini", "rst"}
_FENCE = re.compile(r"^(?P<f>```|~~~)(?P<lang>[\w+-]*)[^\n]*\n.*?^(?P=f)[^\n]*$", re.S | re.M)
_GENERATED = re.compile(r"<!-- generated: (?P<name>.+?) -->.*?<!-- (?:/generated|end: (?P=name)) -->", re.S)
_COMMENT = re.compile(r"<!--.*?-->", re.S)
_INLINE_CODE = re.compile(r"(`+)(?:(?!\1).)+?\1", re.S)
_LINK_TARGET = re.compile(r"\]\([^)]*\)")
_URL = re.compile(r"https?://\S+")


def prose(text):
    """``text`` with code blocks, inline code, generated blocks, comments and link targets blanked
    (newlines kept, so line numbers still point into the file)."""
    blank = lambda m: re.sub(r"[^\n]", " ", m.group(0))  # noqa: E731
    text = _GENERATED.sub(blank, text)
    text = _FENCE.sub(lambda m: blank(m) if m.group("lang").lower() in CODE_LANGS else _fence_lines(m), text)
    for pat in (_COMMENT, _INLINE_CODE, _LINK_TARGET, _URL):
        text = pat.sub(blank, text)
    return text


def _fence_lines(m):
    """A text block kept as prose but for its fence lines."""
    lines = m.group(0).split("\n")
    return "\n".join([" " * len(lines[0])] + lines[1:-1] + [" " * len(lines[-1])])


# -- what a measurement looks like -----------------------------------------------------------------------------
# Allowed by form: settings and parameters ("R = 1", "0.75 e", "8x16", "4x4 pattern", "128 bins",
# "1024-spp", "1e-5"), section and version numbers ("3.4", "torch 2.13.0"). Caught: a number with a
# unit of time, memory or throughput; a factor ("3.4x"); a percentage; a decimal of three or more
# places ("0.9692"); a decimal just after SSIM or MAE ("SSIM 0.95").

_NUM = r"(?<![\w.])\d+(?:[.,]\d+)?"
UNITS = (r"ms|s|sec|seconds?|mins?|minutes?|hours?|us|µs|ns|KB|KiB|MB|MiB|GB|GiB|TB|B/px|bytes|"
         r"fps|[MG]?rays/s|views/s|maps/s|samples/s|frames/s|it/s")
MEASUREMENT = re.compile(
    rf"{_NUM}\s*(?:{UNITS})(?![\w/])"          # 12 ms, 1.5 s, 29 bytes, 5.6 views/s
    rf"|(?<![\"'])\b{_NUM}[x×](?![\w\d\"'])"       # 3.4x, 20x (not 8x16, 4x4, "0.05x")
    rf"|{_NUM}\s*%"                            # 0.06 %, 18%
    r"|(?<![\w.])\d*\.\d{3,}(?![\d.])"         # 0.9692, .0108
    r"|\b(?:SSIM|MAE)\b[^.\n]{0,20}?(?<![\w.])\d*\.\d+")  # SSIM 0.95


def hand_typed(text):
    """(line number, figure) for each measurement-like figure in the prose of ``text``."""
    body = prose(text)
    return [(body.count("\n", 0, m.start()) + 1, m.group(0).strip()) for m in MEASUREMENT.finditer(body)]


@pytest.mark.parametrize("s", [
    "the march takes 12 ms here", "3.4x faster than the oracle", "a held-out SSIM of 0.9692",
    "pixels off by more than a half: 0.06 %", "the first call takes 1.5 s", "5.6 views/s on 2 cores",
    "16 bytes per pixel", "18% of the run", "SSIM 0.95 to 0.98", "about 190 MB", "20x the torch march",
    "```text\nvsao fast      25.4 ms  0.9528\n```", "```\nspeed-up 3.4x\n```",
])
def test_checker_catches_measurements(s):
    assert hand_typed(s), s


@pytest.mark.parametrize("s", [
    "R = 1", "a thickness of 0.75 e", "8x16 settings", "a 4x4 ordered pattern", "see section 3.4",
    "128 bins per pixel", "a 1024-spp reference", "an offset of 1e-5 of the diagonal", "torch 2.13.0",
    "inline `12 ms` in code", "```bash\ntime vsao demo  # 12 ms\n```", "0.5 R behind it", "7 x 7 pixels x 33 bins", "2 cores",
    "<!-- generated: x -->\n12 ms, 3.4x\n<!-- /generated -->", "[link](results/trade_640/trade.md)",
    "a radius of 0.3 units", "fold 3 of 4", "the 2026-12-21 run", "```bash\nvsao ao --radius 0.05x\n```",
    "```text\nbake(spec=BakeSpec(radius=\"0.05x\"))\n```", "```python\nprint(f'{t:.1f} ms')  # 12 ms\n```",
])
def test_checker_allows_settings(s):
    assert not hand_typed(s), hand_typed(s)


def test_checker_keeps_line_numbers():
    assert hand_typed("a\n```python\n1 ms\n```\nb 2 ms\n```text\n3x\n```") == [(5, "2 ms"), (7, "3x")]


@pytest.mark.parametrize("page", PAGES, ids=lambda p: os.path.relpath(p, ROOT))
def test_no_figure_typed_by_hand(page):
    with open(page) as f:
        found = hand_typed(f.read())
    assert not found, (f"{os.path.relpath(page, ROOT)}: figures typed by hand (put them in a generated block "
                       f"filled by scripts/readme_tables.py from benchmarks/results, or in code): "
                       + "; ".join(f"line {n}: {s!r}" for n, s in found))


def test_generated_blocks_up_to_date(tmp_path):
    """The generator on the checked-in results leaves README.md and docs/*.md unchanged."""
    gen = _generator()
    (tmp_path / "docs").mkdir()
    for page in PAGES:
        shutil.copy(page, tmp_path / os.path.relpath(page, ROOT))
    gen.main(["--root", str(tmp_path)])
    stale = []
    for page in PAGES:
        with open(page) as a, open(tmp_path / os.path.relpath(page, ROOT)) as b:
            if a.read() != b.read():
                stale.append(os.path.relpath(page, ROOT))
    assert not stale, f"generated blocks out of date in {stale}: run `python scripts/readme_tables.py`"


def test_every_block_is_known_and_filled():
    """Every generated block names a results file or a known block, and the generator fills it."""
    gen = _generator()
    names = []
    for page in PAGES:
        with open(page) as f:
            names += [m.group("name").strip() for m in gen.BLOCK.finditer(f.read())]
    assert any(n.startswith("file=") for n in names)
    for name in dict.fromkeys(names):
        body = gen.make(name)
        assert body.strip(), name
        if name.startswith("file="):
            assert "Regenerate: `python " in body and "scripts/readme_tables.py" in body, name
