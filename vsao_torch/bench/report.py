"""Tables and figures of the benchmarks: the trade's targets table and
Pareto plots, the cost tables and plots, and the ``vsao demo`` figure.
Everything here reads rows already measured; nothing is timed."""
from __future__ import annotations

import numpy as np

from ..io import atomic_path
from .trade import FAMILIES, TARGETS

__all__ = ["fastest_reaching", "trade_tables", "pareto_figure", "cost_tables", "cost_figure", "demo_figure"]


def _figure_module():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _case(r):
    """A row's case: its size, and its radius scale when not 1."""
    return r.get("case", r["size"])


def _nanmean(vals):
    vals = [v for v in vals if v is not None and not (isinstance(v, float) and np.isnan(v))]
    return float(np.mean(vals)) if vals else float("nan")


_SCORES = ("ssim", "ssim_gaussian", "mae", "contact_mae", "gross")


def _by_scene(rows, size):
    """(scene, family, setting) -> means over the scene's views of case ``size``
    (``ms``: of its timed view; rows without ``view`` are one view each)."""
    acc = {}
    for r in rows:
        if _case(r) == size:
            acc.setdefault((r["scene"], r["family"], r["setting"]), []).append(r)
    return {k: dict(**{m: _nanmean([r.get(m) for r in v]) for m in _SCORES}, ms=_nanmean([r["ms"] for r in v]),
                    kind=v[0].get("kind", "other"), views=len(v)) for k, v in acc.items()}


def _mean_by_setting(rows, size):
    """(family, setting) -> mean SSIM, MAE, gross share and ms over the scenes of case ``size``."""
    acc = {}
    for (_, fam, setting), m in _by_scene(rows, size).items():
        acc.setdefault((fam, setting), []).append(m)
    return {k: dict(**{m: _nanmean([x[m] for x in v]) for m in _SCORES}, ms=_nanmean([x["ms"] for x in v]), n=len(v))
            for k, v in acc.items()}


def fastest_reaching(means, target):
    """family -> (setting, ms, ssim) of its fastest setting whose mean SSIM >= target, or None."""
    best = {}
    for (family, setting), m in means.items():
        if m["ssim"] >= target and (family not in best or m["ms"] < best[family][1]):
            best[family] = (setting, m["ms"], m["ssim"])
    return best


def _pct(v):
    return "-" if np.isnan(v) else f"{100 * v:.2f} %"


def _cv_cells(cv):
    m, w = cv["mean"], cv["worst"]
    return (f"{m['ssim']:.4f} / {w['ssim']:.4f} | {m['mae']:.4f} / {w['mae']:.4f} | "
            f"{_pct(m['gross'])} / {_pct(w['gross'])}")


def _held_out_tables(case_rows, means, scenes, meta):
    """The hold-out by scene: folds, every fixed setting's held-out mean and
    worst fold, each family's best setting chosen on the training folds, and
    the table per scene kind."""
    from .folds import DEFAULT_FOLDS, FOLD_SEED, best_by, cross_validate, fixed, scene_folds
    from .trade import DEFAULTS

    k = min(int(meta.get("folds", DEFAULT_FOLDS)), len(scenes))
    if k < 2:
        return ["Hold-out by scene: needs at least two scenes (one scene: no fold to hold out).", ""]
    kinds = {r["scene"]: r.get("kind", "other") for r in case_rows}
    folds = scene_folds(scenes, k, int(meta.get("fold_seed", FOLD_SEED)), kinds)
    md = [f"Hold-out by scene: {k} folds, stratified by scene kind (`vsao_torch.bench.scene_folds`); every view "
          "of a held-out scene is scored, none is seen by a choice. Cells: mean over folds / worst fold.", ""]
    md += [f"- fold {i}: {', '.join(f)}" for i, f in enumerate(folds)] + [""]
    md += ["Fixed settings, held out by scene:", "",
           "| method | setting | ms | SSIM (all) | MAE (all) | > 0.5 off (all) | SSIM held out | MAE held out "
           "| > 0.5 off held out |", "|---|---|---|---|---|---|---|---|---|"]
    for (fam, setting), m in sorted(means.items(), key=lambda kv: (FAMILIES.index(kv[0][0]), kv[1]["ms"])):
        cv = cross_validate(case_rows, fixed((fam, setting)), folds)
        md.append(f"| {fam} | {setting} | {m['ms']:.0f} | {m['ssim']:.4f} | {m['mae']:.4f} | {_pct(m['gross'])} "
                  f"| {_cv_cells(cv)} |")
    md += ["", "Best setting of each family, chosen by mean SSIM on the training folds and scored on the held-out "
           "fold (the cross-validated estimate of picking a family's best):", "",
           "| method | SSIM held out | MAE held out | > 0.5 off held out | chosen per fold |", "|---|---|---|---|---|"]
    for fam in FAMILIES:
        if not any(f == fam for f, _ in means):
            continue
        cv = cross_validate(case_rows, best_by(lambda r: (r["family"], r["setting"]), "ssim",
                                               allowed=lambda r, fam=fam: r["family"] == fam), folds)
        md.append(f"| {fam} | {_cv_cells(cv)} | {'; '.join(f['setting'][1] for f in cv['folds'])} |")
    by_scene = _by_scene(case_rows, _case(case_rows[0]))
    fams = [f for f in FAMILIES if (f, DEFAULTS.get(f)) in means]
    md += ["", "Per scene kind, each family at its default setting: SSIM / MAE / > 0.5 off (mean over the kind's "
           "scenes and their views):", "",
           "| kind | scenes | " + " | ".join(f"{f} {DEFAULTS[f]}" for f in fams) + " |", "|---" * (len(fams) + 2) + "|"]
    for kind in sorted(set(kinds.values())):
        names = [n for n in scenes if kinds[n] == kind]
        cells = []
        for f in fams:
            pts = [by_scene[(n, f, DEFAULTS[f])] for n in names if (n, f, DEFAULTS[f]) in by_scene]
            cells.append(f"{_nanmean([p['ssim'] for p in pts]):.3f} / {_nanmean([p['mae'] for p in pts]):.3f} / "
                         f"{_pct(_nanmean([p['gross'] for p in pts]))}" if pts else "-")
        md.append(f"| {kind} | {len(names)} | " + " | ".join(cells) + " |")
    md.append("")
    return md


def trade_tables(rows, meta) -> str:
    sizes = list(dict.fromkeys(_case(r) for r in rows))
    scenes = list(dict.fromkeys(r["scene"] for r in rows))
    views = meta.get("views", [meta.get("view")])
    timed = meta.get("timed_view", views[0])
    # the machine, date and command head the file (the harness's header)
    md = [f"Scenes: {', '.join(scenes)} (views {', '.join(map(str, views))}); "
          f"reference {meta['ref_spp']} spp Embree. Scores: mean over each scene's views, then over scenes. "
          f"ms = median after a warm-up, timed on view {timed} of each scene only (time depends on the setting, "
          "not the view), mean over scenes. SSIM: scikit-image's uniform 7x7 window (the one every table ranks by); SSIM (G): "
          "Wang et al.'s Gaussian window (sigma 1.5), as papers report it. > 0.5 off: share of foreground "
          "pixels with |AO - reference| > 0.5.", ""]
    for size in sizes:
        means = _mean_by_setting(rows, size)
        md += [f"### {size}: fastest setting reaching a mean SSIM", "",
               "| method | " + " | ".join(f"SSIM >= {t:.2f}" for t in TARGETS) + " | best mean SSIM (setting, ms) |",
               "|---" * (len(TARGETS) + 2) + "|"]
        for fam in FAMILIES:
            pts = {k: v for k, v in means.items() if k[0] == fam}
            if not pts:
                continue
            cells = []
            for t in TARGETS:
                hit = fastest_reaching(pts, t).get(fam)
                cells.append(f"{hit[0]}: {hit[1]:.0f} ms" if hit else "not reached")
            (_, bs), bm = max(pts.items(), key=lambda kv: kv[1]["ssim"])
            md.append(f"| {fam} | " + " | ".join(cells) + f" | {bm['ssim']:.3f} ({bs}, {bm['ms']:.0f} ms) |")
        md += ["", f"All settings at {size} (means over scenes):", "",
               "| method | setting | ms | SSIM | SSIM (G) | MAE | > 0.5 off |", "|---|---|---|---|---|---|---|"]
        for (fam, setting), m in sorted(means.items(), key=lambda kv: (FAMILIES.index(kv[0][0]), kv[1]["ms"])):
            md.append(f"| {fam} | {setting} | {m['ms']:.0f} | {m['ssim']:.4f} | {m['ssim_gaussian']:.4f} "
                      f"| {m['mae']:.4f} | {_pct(m['gross'])} |")
        md.append("")
        md += [f"### {size}: held out by scene", ""]
        md += _held_out_tables([r for r in rows if _case(r) == size], means, scenes, meta)
    md += ["Per scene, best SSIM of each family (setting; mean over the scene's views):", "",
           "| scene | kind | size | " + " | ".join(FAMILIES) + " |", "|---" * (len(FAMILIES) + 3) + "|"]
    for size in sizes:
        by_scene = _by_scene(rows, size)
        for scene in scenes:
            cells = []
            for fam in FAMILIES:
                pts = [(k[2], m) for k, m in by_scene.items() if k[0] == scene and k[1] == fam]
                b = max(pts, key=lambda p: p[1]["ssim"]) if pts else None
                cells.append(f"{b[1]['ssim']:.3f} ({b[0]})" if b else "-")
            kind = next((m["kind"] for k, m in by_scene.items() if k[0] == scene), "-")
            md.append(f"| {scene} | {kind} | {size} | " + " | ".join(cells) + " |")
    return "\n".join(md) + "\n"


_STYLE = {"vsao": ("C0", "o"), "vsao mesh": ("C9", "D"), "ssao": ("C1", "v"), "hbao": ("C2", "^"),
          "gtao": ("C3", "s"), "vbao": ("C4", "P"), "embree": ("k", "x")}


def _front(pts):
    """The Pareto front of (ms, ssim) points: each faster than every better one."""
    front, best = [], -1.0
    for ms, q in sorted(pts):
        if q > best:
            front.append((ms, q))
            best = q
    return front


def _panel(ax, series, title, legend=False):
    for fam, pts in series.items():
        c, mk = _STYLE[fam]
        ax.scatter([p[0] for p in pts], [p[1] for p in pts], marker=mk, color=c, s=14, alpha=0.45, lw=0)
        f = _front(pts)
        ax.plot([p[0] for p in f], [p[1] for p in f], marker=mk, color=c, ms=4, lw=1.2, label=fam)
    for t in TARGETS:
        ax.axhline(t, color="0.8", lw=0.6, zorder=0)
    ax.set_xscale("log")
    lo = min([q for pts in series.values() for _, q in pts] + [0.9])
    ax.set_ylim(max(0.5, lo - 0.02), 1.0)
    ax.set_title(title, fontsize=9)
    ax.set_xlabel("ms (log)", fontsize=8)
    ax.set_ylabel("SSIM vs reference", fontsize=8)
    ax.tick_params(labelsize=7)
    if legend:
        ax.legend(fontsize=7, loc="lower right")


def _series(rows, size, scene=None):
    if scene is None:
        means = _mean_by_setting(rows, size)
        return {f: [(m["ms"], m["ssim"]) for (g, _), m in means.items() if g == f]
                for f in FAMILIES if any(g == f for g, _ in means)}
    out = {}
    for (sc, fam, _), m in _by_scene(rows, size).items():
        if sc == scene:
            out.setdefault(fam, []).append((m["ms"], m["ssim"]))
    return {f: out[f] for f in FAMILIES if f in out}


def pareto_figure(rows, path, mean_path=None):
    """Time (log) vs SSIM, one panel per (scene, size): every setting as a
    faint point, each family's Pareto front as a line. ``mean_path``: one
    panel per size of the means over scenes."""
    plt = _figure_module()

    sizes = list(dict.fromkeys(_case(r) for r in rows))
    scenes = list(dict.fromkeys(r["scene"] for r in rows))
    panels = [(size, scene) for size in sizes for scene in scenes]
    cols = min(4, len(panels))
    nrow = -(-len(panels) // cols)
    fig, axes = plt.subplots(nrow, cols, figsize=(4.0 * cols, 3.2 * nrow), squeeze=False)
    for k, ax in enumerate(axes.flat):
        if k < len(panels):
            size, scene = panels[k]
            _panel(ax, _series(rows, size, scene), f"{scene}, {size}", legend=k == 0)
        else:
            ax.axis("off")
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=75, format="png")
    plt.close(fig)
    if mean_path:
        fig, axes = plt.subplots(1, len(sizes), figsize=(6.0 * len(sizes), 4.2), squeeze=False)
        for ax, size in zip(axes[0], sizes):
            _panel(ax, _series(rows, size), f"mean over {len(scenes)} scenes, {size}", legend=True)
        fig.tight_layout()
        with atomic_path(mean_path) as tmp:
            fig.savefig(tmp, dpi=80, format="png")
        plt.close(fig)


def _bytes_per_px(row) -> float:
    w, h = map(int, row["size"].split("x"))
    return row["peak_mib"] * 2**20 / (w * h)


def cost_tables(rows, meta) -> str:
    md = [f"Scene: {meta['scene']}. ms = median after a warm-up; peak = extra "
          "memory during one run (CPU: resident set above its level before the run, sampled every ms, "
          "after returning freed heap pages to the OS).", ""]
    base = next((r["size"] for r in rows if r["axis"] != "resolution"), "")
    for axis, head in (("resolution", "size (R = 1)"), ("bins", f"bins (vsao balanced, {base})"),
                       ("radius", f"radius ({base})")):
        pts = [r for r in rows if r["axis"] == axis]
        xs = list(dict.fromkeys(r["x"] for r in pts))
        methods = list(dict.fromkeys(f"{r['family']} {r['setting']}" for r in pts))
        md += [f"Against {axis}: ms / peak MiB (bytes per pixel of the image)", "", f"| {head} | " + " | ".join(methods) + " |",
               "|---" * (len(methods) + 1) + "|"]
        for x in xs:
            cells = []
            for m in methods:
                r = [q for q in pts if q["x"] == x and f"{q['family']} {q['setting']}" == m]
                cells.append(f"{r[0]['ms']:.0f} / {r[0]['peak_mib']:.0f} ({_bytes_per_px(r[0]):.0f})" if r else "-")
            fg = next(q["fg_px"] for q in pts if q["x"] == x)
            md.append(f"| {x} ({fg} fg px) | " + " | ".join(cells) + " |")
        md.append("")
    return "\n".join(md) + "\n"


def cost_figure(rows, path):
    """Time (top) and peak memory (bottom) against foreground pixels, bins and radius."""
    plt = _figure_module()
    from matplotlib.ticker import FuncFormatter

    plain = FuncFormatter(lambda v, _: f"{v:g}")
    fig, axes = plt.subplots(2, 3, figsize=(13, 6.5))
    for c, axis in enumerate(("resolution", "bins", "radius")):
        pts = [r for r in rows if r["axis"] == axis]
        for m in dict.fromkeys((r["family"], r["setting"]) for r in pts):
            q = [r for r in pts if (r["family"], r["setting"]) == m]
            xs = [r["fg_px"] if axis == "resolution" else float(r["x"]) for r in q]
            col, mk = _STYLE[m[0]]
            ls = "--" if m == ("vsao", "balanced") else "-"
            for row, key in ((0, "ms"), (1, "peak_mib")):
                axes[row, c].plot(xs, [r[key] for r in q], marker=mk, color=col, ls=ls, ms=4, lw=1,
                                  label=f"{m[0]} {m[1]}")
        for row, lab in ((0, "ms"), (1, "peak MiB")):
            ax = axes[row, c]
            if axis == "resolution":
                ax.set_xscale("log")
                ax.set_yscale("log")
            else:
                ax.set_xscale("log", base=2)
                ax.set_ylim(0, 1.15 * max(r["ms" if row == 0 else "peak_mib"] for r in pts))
            ax.xaxis.set_major_formatter(plain)
            ax.xaxis.set_minor_formatter(FuncFormatter(lambda v, _: ""))
            ax.yaxis.set_major_formatter(plain)
            ax.set_xlabel({"resolution": "foreground pixels", "bins": "bins (vsao balanced)",
                           "radius": "radius"}[axis], fontsize=8)
            ax.set_ylabel(lab, fontsize=8)
            ax.tick_params(labelsize=7)
        axes[0, c].set_title(f"cost vs {axis}", fontsize=9)
        axes[0, c].legend(fontsize=6)
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=75, format="png")
    plt.close(fig)


def demo_figure(path, depth, normals, poster, ao, ref):
    """depth | normals | VSAO poster | VSAO accurate | reference | ``|error|`` strip, one PNG."""
    plt = _figure_module()
    d = depth[0, 0].numpy()
    fg = d > 0
    dv = np.where(fg, d, np.nan)
    n = normals[0].permute(1, 2, 0).numpy() * 0.5 + 0.5
    n[~fg] = 1
    a, r = ao[0, 0].numpy(), ref[0, 0].numpy()
    panels = [(dv, "depth", "viridis", None), (n, "normals (view)", None, None),
              (poster[0, 0].numpy(), "VSAO poster", "gray", (0, 1)), (a, "VSAO accurate", "gray", (0, 1)),
              (r, "reference (Embree)", "gray", (0, 1)),
              (np.where(fg, np.abs(a - r), np.nan), "|accurate - reference|", "magma", (0, 0.5))]
    fig, axes = plt.subplots(1, 6, figsize=(20, 3.1))
    for ax, (img, title, cmap, lim) in zip(axes, panels):
        kw = {} if lim is None else dict(vmin=lim[0], vmax=lim[1])
        im = ax.imshow(img, cmap=cmap, **kw)
        ax.set_title(title)
        ax.axis("off")
        if title.startswith("|"):
            fig.colorbar(im, ax=ax, fraction=0.035)
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=80, format="png")
    plt.close(fig)
