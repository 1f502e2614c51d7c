"""Write the measured tables into README.md and docs/*.md from the files the benchmarks wrote, so
that no figure there is typed by hand: each block between ``<!-- generated: NAME -->`` and
``<!-- /generated -->`` (or the older ``<!-- end: NAME -->``) is replaced by what NAME gives.

    python benchmarks/<study>.py           # writes benchmarks/results/<study>.json and .md
    python scripts/readme_tables.py        # then copies the numbers into README.md and docs/*.md

NAME is one of

- ``file=PATH``: the markdown table file PATH (relative to the repository, under
  benchmarks/results/), copied whole, so a change of its format flows through; ``file=PATH#HEADING``
  copies only the section under the heading HEADING (to the next heading of its level or above).
  Headings inside are moved below the page's (``#`` becomes ``####``). A source line follows:
  the file, its machine and date (from the JSON beside it) and the command that regenerates it.
- ``choosing``: a summary of the trade (benchmarks/results/trade/trade.json): per family, its best
  held-out setting.

``--root DIR`` rewrites the README.md and docs/*.md of another folder (the test runs it on a
temporary copy); the results are always read from this checkout's benchmarks/results.
"""
import argparse
import glob
import json
import os
import re
import shlex
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
RESULTS = os.path.join(ROOT, "benchmarks", "results")
sys.path.insert(0, ROOT)

#: The command that wrote each results file, for the files written before the benchmark harness
#: recorded its own ``command`` in the JSON (the JSON's wins where it has one).
COMMANDS = {
    "trade/trade": "python benchmarks/trade.py --skip-cost",
    "trade/cost": "python benchmarks/trade.py",
    "trade_640/trade": "python benchmarks/trade.py --out benchmarks/results/trade_640 --sizes 640x480 --skip-cost",
    "trade_radius/trade": ("python benchmarks/trade.py --out benchmarks/results/trade_radius "
                           "--radius-scales 0.5 2 --skip-cost"),
    "tune/tune": "python benchmarks/tune_presets.py",
    "reference_agreement": "python benchmarks/reference_agreement.py --meshes bunny.obj teddy2_VHACD_CHs.obj duck.obj",
    "mesh_specks_before": "python benchmarks/mesh_specks.py (on the commit before the mesh-specks fix)",
}
#: The day each results file was last committed, for files whose JSON has no ``date`` yet
#: (``git log -1 --format=%as -- FILE``); a rerun through the harness records its own.
DATES = {
    "accuracy_suite": "2026-12-14", "dataset_speed": "2026-12-14", "first_call": "2026-12-14",
    "kernel_strategies": "2026-12-14", "kernels_speed": "2026-12-14", "load_speed": "2026-12-21",
    "loader_speed": "2026-12-14", "memory": "2026-12-14", "mesh_specks": "2026-12-21",
    "mesh_specks_before": "2026-12-21", "peers_speed": "2026-12-21", "pyramid": "2026-12-14",
    "reference_agreement": "2026-12-13", "reference_speed": "2026-12-14", "sensor_depth": "2026-12-21",
    "soft_ao": "2026-12-14", "soft_fit": "2026-12-14", "soft_refine": "2026-12-14", "thickness": "2026-12-21",
    "vsao_speed": "2026-12-14", "trade/cost": "2026-12-14", "trade/trade": "2026-12-21",
    "trade_640/trade": "2026-12-14", "trade_radius/trade": "2026-12-14", "trade_suite/trade": "2026-12-14",
    "tune/tune": "2026-12-21",
}
#: Heading levels added to a copied file's headings, so its ``#`` sits below a page's ``###``.
HEADING_SHIFT = 3


def _read(*parts):
    with open(os.path.join(RESULTS, *parts)) as f:
        return f.read()


def _stem(path):
    """benchmarks/results/trade/trade.md -> "trade/trade" (the key of COMMANDS and DATES)."""
    rel = os.path.relpath(os.path.join(ROOT, path), RESULTS)
    if rel.startswith(".."):
        raise ValueError(f"{path}: generated blocks copy files under benchmarks/results only")
    return os.path.splitext(rel)[0]


def _meta(stem):
    """(machine, date, command) of a results file, from its JSON where recorded."""
    data = {}
    try:
        data = json.loads(_read(stem + ".json"))
    except (OSError, ValueError):
        pass
    meta = data.get("meta", {}) if isinstance(data.get("meta"), dict) else {}
    machine = data.get("machine") or meta.get("machine") or "machine not recorded"
    if isinstance(machine, dict):
        machine = ", ".join(f"{v}" for v in machine.values())
    if data.get("date"):
        date = f"measured {str(data['date'])[:10]}"
    else:  # before the harness: the day the file was committed
        date = f"committed {DATES[stem]}" if stem in DATES else "date not recorded"
    command = data.get("command") or COMMANDS.get(stem) or f"python benchmarks/{os.path.basename(stem)}.py"
    if isinstance(command, (list, tuple)):
        command = shlex.join(str(c) for c in command)
    return str(machine), date, str(command)


def source_line(path):
    machine, date, command = _meta(_stem(path))
    return (f"*Source: `{path}`; {machine}; {date}. Regenerate: `{command}`, "
            f"then `python scripts/readme_tables.py`.*")


def _section(md, heading):
    """The lines under the heading whose text is ``heading``, to the next heading of its level or above."""
    lines = md.splitlines()
    for i, line in enumerate(lines):
        m = re.match(r"(#+)\s+(.*?)\s*$", line)
        if m and m.group(2) == heading:
            level = len(m.group(1))
            out = []
            for nxt in lines[i + 1:]:
                h = re.match(r"(#+)\s", nxt)
                if h and len(h.group(1)) <= level:
                    break
                out.append(nxt)
            return "\n".join(out)
    raise KeyError(f"no heading {heading!r}")


def _shift_headings(md):
    return re.sub(r"^(#{1,6})(?=\s)", lambda m: "#" * min(6, len(m.group(1)) + HEADING_SHIFT), md, flags=re.M)


def table_file(spec):
    """``file=PATH`` or ``file=PATH#HEADING``: that file (or section), then its source line."""
    path, _, heading = spec.partition("#")
    with open(os.path.join(ROOT, path)) as f:
        md = f.read()
    if heading:
        md = _section(md, heading)
    return _shift_headings(md.strip()) + "\n\n" + source_line(path)


def choosing():
    from vsao_torch.bench.folds import best_by, cross_validate, scene_folds

    data = json.loads(_read("trade", "trade.json"))
    rows = [r for r in data["rows"] if r.get("case", r["size"]) == "320x240"]
    scenes = list(dict.fromkeys(r["scene"] for r in rows))
    kinds = {r["scene"]: r.get("kind", "other") for r in rows}
    folds = scene_folds(scenes, int(data.get("folds", 4)), int(data.get("fold_seed", 3)), kinds)
    ms = {}
    for r in rows:
        if r.get("ms") is not None:
            ms.setdefault((r["family"], r["setting"]), []).append(r["ms"])
    lines = ["| method | best setting (chosen per fold) | ms | SSIM held out (mean / worst fold) | "
             "MAE held out (mean / worst) |", "|---|---|---|---|---|"]
    for fam in dict.fromkeys(r["family"] for r in rows):
        cv = cross_validate(rows, best_by(lambda r: (r["family"], r["setting"]), "ssim",
                                          allowed=lambda r, fam=fam: r["family"] == fam), folds)
        chosen = list(dict.fromkeys(f["setting"][1] for f in cv["folds"]))
        t = [sum(ms[(fam, s)]) / len(ms[(fam, s)]) for s in chosen if (fam, s) in ms]
        lines.append(f"| {fam} | {'; '.join(chosen)} | {' / '.join(f'{v:.0f}' for v in t)} | "
                     f"{cv['mean']['ssim']:.4f} / {cv['worst']['ssim']:.4f} | "
                     f"{cv['mean']['mae']:.4f} / {cv['worst']['mae']:.4f} |")
    return "\n".join(lines) + f"\n\n*{len(scenes)} scenes, every view, {len(folds)} folds; from `benchmarks/results/trade/trade.json`.*"


BLOCKS = {"choosing": choosing}

#: One generated block: its opening comment, the body, and the end marker (``<!-- /generated -->``,
#: or ``<!-- end: NAME -->`` as the README's first blocks were written).
BLOCK = re.compile(r"(?P<open><!-- generated: (?P<name>.+?) -->\n)(?P<body>.*?)"
                   r"(?P<end><!-- (?:/generated|end: (?P=name)) -->)", re.S)


def make(name):
    if name.startswith("file="):
        return table_file(name[len("file="):])
    if name not in BLOCKS:
        raise KeyError(f"unknown generated block {name!r} (known: {sorted(BLOCKS)} and file=PATH)")
    return BLOCKS[name]()


def fill(text):
    """``text`` with every generated block rewritten from the results files."""
    cache = {}

    def sub(m):
        name = m.group("name").strip()
        if name not in cache:
            cache[name] = make(name)
        return m.group("open") + cache[name] + "\n" + m.group("end")

    return BLOCK.sub(sub, text)


def pages(root):
    """README.md and docs/*.md under ``root``: the files that hold generated blocks."""
    return [p for p in [os.path.join(root, "README.md")] + sorted(glob.glob(os.path.join(root, "docs", "*.md")))
            if os.path.isfile(p)]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--root", default=ROOT, help="the checkout whose README.md and docs/*.md are rewritten "
                                                 "(default: this one)")
    args = ap.parse_args(argv)
    for path in pages(args.root):
        with open(path) as f:
            text = f.read()
        new = fill(text)
        if new != text:
            with open(path, "w") as f:
                f.write(new)


if __name__ == "__main__":
    main()
