"""Write the measured tables into README.md from the files the benchmarks wrote, so that no figure
there is typed by hand: each block between ``<!-- generated: NAME -->`` and ``<!-- end: NAME -->``
is replaced by what NAME's source gives.

    python scripts/readme_tables.py        # after benchmarks/trade.py, load_speed.py, peers_speed.py

- ``held-out``: benchmarks/results/trade/trade.md, the section "320x240: held out by scene";
- ``choosing``: a summary of the same run (trade.json): per family, its best held-out setting;
- ``verdict``: issue 22's targets on the same run (:func:`vsao_torch.bench.report.targets_table`);
- ``load``: benchmarks/results/load_speed.md; ``peers``: benchmarks/results/peers_speed.md.
"""
import json
import os
import re
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
RESULTS = os.path.join(ROOT, "benchmarks", "results")
sys.path.insert(0, ROOT)


def _read(*parts):
    with open(os.path.join(RESULTS, *parts)) as f:
        return f.read()


def held_out():
    md = _read("trade", "trade.md")
    start = md.index("### 320x240: held out by scene")
    end = md.index("Per scene, best SSIM", start)
    body = md[start:end].split("\n", 1)[1].strip()
    head = md.split("\n", 1)[0]  # the machine line
    return f"{head}\n\n{body}\n\n*Source: `benchmarks/results/trade/trade.md` (`python benchmarks/trade.py --skip-cost`).*"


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


def verdict():
    from vsao_torch.bench.report import _mean_by_setting, targets_table

    data = json.loads(_read("trade", "trade.json"))
    rows = [r for r in data["rows"] if r.get("case", r["size"]) == "320x240"]
    scenes = list(dict.fromkeys(r["scene"] for r in rows))
    return "\n".join(targets_table(rows, _mean_by_setting(rows, "320x240"), scenes, data)).strip()


def _table_file(name):
    return _read(name).strip() + f"\n\n*Source: `benchmarks/results/{name}`.*"


BLOCKS = {"held-out": held_out, "choosing": choosing, "verdict": verdict, "load": lambda: _table_file("load_speed.md"),
          "peers": lambda: _table_file("peers_speed.md")}


def main():
    path = os.path.join(ROOT, "README.md")
    text = open(path).read()
    for name, make in BLOCKS.items():
        pat = re.compile(rf"(<!-- generated: {name} -->\n).*?(<!-- end: {name} -->)", re.S)
        if pat.search(text):
            text = pat.sub(lambda m: m.group(1) + make() + "\n" + m.group(2), text)
    with open(path, "w") as f:
        f.write(text)


if __name__ == "__main__":
    main()
