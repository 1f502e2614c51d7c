"""Score every VSAO preset and variant against a high-spp Embree reference on
the scene suite (vsao_torch.scenes.scene_suite): SSIM, foreground MAE and
contact MAE and the share of pixels off by > 0.5 per scene and view; means
over every view, and held out by scene (k folds stratified by kind,
`vsao_torch.bench.scene_folds`: each preset's mean over the folds and its
worst fold). The presets are fixed here; what was tuned or fitted on which
scenes is benchmarks/tune_presets.py's and benchmarks/soft_fit.py's to say.

    python benchmarks/accuracy_suite.py [--spp 1024] [--width 240 --height 180] [--out benchmarks/results]

References are cached under OUT/cache (delete it to recompute). Writes
accuracy_suite.json, accuracy_suite.md and accuracy_grid.png to OUT.

--smoke: one scene (box_on_plane), one view, 32x24, a 16-spp reference.
"""
import os
import sys
import time

import numpy as np
from tqdm import tqdm

from vsao_torch import render_gbuffer, score
from vsao_torch.bench import cached_reference, cross_validate, fixed, scene_folds
from vsao_torch.bench.harness import Benchmark, save_figure
from vsao_torch.embree import EmbreeScene
from vsao_torch.methods.registry import METHODS, Inputs
from vsao_torch.scenes import scene_suite

#: name -> (registry method, settings): the VSAO variants scored.
VARIANTS = {
    "poster": ("vsao", dict(preset="poster")),
    "fast": ("vsao", dict(preset="fast")),
    "balanced": ("vsao", dict(preset="balanced")),
    "accurate": ("vsao", dict(preset="accurate")),
    "fitted": ("vsao", dict(preset="fitted")),
    "accurate, no blur": ("vsao", dict(preset="accurate", blur=False)),
    "accurate, camera near/far": ("vsao", dict(preset="accurate", near="znear", far="zfar")),
    "accurate, mesh layers": ("vsao mesh", dict(preset="accurate")),
    "fast, mesh layers": ("vsao mesh", dict(preset="fast")),
    "fitted, mesh layers": ("vsao mesh", dict(preset="fitted")),
}
#: The view of each scene shown in accuracy_grid.png (the held-out view; --smoke: its only view, 0).
GRID_VIEW = 2

bench = Benchmark("accuracy_suite", __doc__, devices=("cpu",))
bench.parser.add_argument("--spp", type=int, default=1024, help="reference rays per pixel (default: %(default)s)")
bench.parser.add_argument("--width", type=int, default=240, help="image width (default: %(default)s)")
bench.parser.add_argument("--height", type=int, default=180, help="image height (default: %(default)s)")
bench.parser.add_argument("--scenes", nargs="*", default=None, help="suite scenes to run (default: all)")
bench.parser.add_argument("--folds", type=int, default=4, help="folds of the hold-out by scene (default: %(default)s)")


def methods(gb, cam, radius, escene):
    """name -> callable returning AO (1, 1, H, W)."""
    x = Inputs(gb.depth, gb.normals, gb.K, escene, [cam])
    out = {}
    for name, (method, settings) in VARIANTS.items():
        settings = {k: getattr(cam, v) if isinstance(v, str) and k in ("near", "far") else v
                    for k, v in settings.items()}
        out[name] = lambda m=METHODS[method], s=settings: m(x, radius, **s)
    return out


def main(argv=None):
    a = bench.parse(argv)
    if a.smoke:
        a.width, a.height, a.spp, a.scenes = 32, 24, 16, ["box_on_plane"]
    grid_view = 0 if a.smoke else GRID_VIEW
    cache = os.path.join(a.out, "cache")
    os.makedirs(cache, exist_ok=True)
    suite = scene_suite(a.width, a.height, names=a.scenes or None)
    if a.smoke:
        suite = [(name, mesh, cams[:1], radius) for name, mesh, cams, radius in suite]
    rows, grid = [], []
    bar = tqdm(total=sum(len(c) for _, _, c, _ in suite), desc="views", file=sys.stderr)
    for name, mesh, cams, radius in suite:
        escene = EmbreeScene(mesh)
        gbs = render_gbuffer(mesh, cams)
        for v, cam in enumerate(cams):
            ref, _ = cached_reference(cache, name, v, escene, cam, radius, a.spp)
            gb = type(gbs)(gbs.depth[v:v + 1], gbs.normals[v:v + 1], gbs.K[v:v + 1], gbs.cam_to_world[v:v + 1],
                           [cam])
            fg = gb.depth > 0
            for method, fn in methods(gb, cam, radius, escene).items():
                t = time.perf_counter()
                ao = fn()
                ms = (time.perf_counter() - t) * 1e3
                s = score(ao, ref, fg)
                rows.append(dict(scene=name, view=v, method=method, ms=ms, **s))
                if v == grid_view:
                    grid.append((name, method, ao[0, 0].numpy(), ref[0, 0].numpy()))
            bar.update(1)
    bar.close()
    names = list(dict.fromkeys(r["method"] for r in rows))

    scenes = list(dict.fromkeys(r["scene"] for r in rows))
    folds = scene_folds(scenes, min(a.folds, len(scenes))) if len(scenes) > 1 else [scenes]

    def mean(method, key, scene=None):
        vals = [r[key] for r in rows if r["method"] == method and scene in (None, r["scene"]) and np.isfinite(r[key])]
        return float(np.mean(vals)) if vals else float("nan")

    summary = {m: dict(all={k: mean(m, k) for k in ("ssim", "mae", "contact_mae", "gross", "ms")},
                       held_out=cross_validate(rows, fixed(m), folds, key=lambda r: r["method"])) for m in names}
    md = [f"Suite at {a.width}x{a.height}, every view, reference {a.spp} spp (Embree). Held out by "
          f"scene: {len(folds)} folds, mean over folds / worst fold.", ""]
    rows_md = []
    for m in names:
        t, cv = summary[m]["all"], summary[m]["held_out"]
        rows_md.append([m, f"{t['ssim']:.4f}", f"{t['mae']:.4f}", f"{t['contact_mae']:.4f}", f"{100 * t['gross']:.2f} %",
                        f"{cv['mean']['ssim']:.4f} / {cv['worst']['ssim']:.4f}",
                        f"{cv['mean']['mae']:.4f} / {cv['worst']['mae']:.4f}", f"{t['ms']:.0f}"])
    md += [bench.table(["method", "SSIM", "MAE", "contact MAE", "> 0.5 off", "SSIM held out", "MAE held out",
                        "ms (mean)"], rows_md),
           "", "Per scene (mean over its views), SSIM / MAE:", "",
           bench.table(["scene", *names], [[scene, *(f"{mean(m, 'ssim', scene):.3f} / {mean(m, 'mae', scene):.3f}"
                                                     for m in names)] for scene in scenes])]
    bench.write(dict(spp=a.spp, size=[a.width, a.height], folds=folds, rows=rows, summary=summary), "\n".join(md))
    _figure(grid, names, bench.path("accuracy_grid.png"))


def _figure(grid, names, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    scenes = list(dict.fromkeys(g[0] for g in grid))
    cols = ["reference"] + [m for m in names if m in ("poster", "fast", "balanced", "accurate",
                                                       "accurate, no blur", "accurate, mesh layers")]
    fig, axes = plt.subplots(len(scenes), len(cols), figsize=(2.2 * len(cols), 1.75 * len(scenes)))
    axes = np.atleast_2d(axes)
    for r, scene in enumerate(scenes):
        for c, col in enumerate(cols):
            ax = axes[r, c]
            hit = [g for g in grid if g[0] == scene and (g[1] == col or (col == "reference" and g[1] == "poster"))]
            if hit:
                img = hit[0][3] if col == "reference" else hit[0][2]
                ax.imshow(img, cmap="gray", vmin=0, vmax=1)
            ax.set_xticks([])
            ax.set_yticks([])
            if r == 0:
                ax.set_title(col, fontsize=8)
            if c == 0:
                ax.set_ylabel(scene, fontsize=7)
    fig.tight_layout()
    save_figure(fig, path, dpi=70)


if __name__ == "__main__":
    main()
