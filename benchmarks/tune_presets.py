"""Tune the oriented presets held out by scene: every (directions, steps,
bins per R) setting of a grid, depth only and with mesh layers, scored on
every view (0, 1, 2) of every suite scene -> mean SSIM, MAE, share of
pixels off by > 0.5 and time; each mode's Pareto front; and each preset's
choice cross-validated by scene.

    python benchmarks/tune_presets.py [--out benchmarks/results/tune] [--width 240 --height 180] [--spp 1024]

Choosing a preset's setting: the setting of best mean SSIM on the training
folds among those no slower than today's preset (its time x (1 +
BUDGET_SLACK)), so `fast` stays fast. That choice is made k times, each
time without the held-out fold's scenes (`vsao_torch.bench.scene_folds`,
stratified by kind), and scored on the held-out fold: the table reports the
mean over folds and the worst fold, beside today's preset scored the same
way, and the setting the rule picks on all scenes (what a preset would be
set to; its cross-validated numbers are the estimate of how it does on
scenes it has not seen). No view of a held-out scene reaches a choice.

Time (median of 3 after a warm-up; time depends on the setting far more
than on the scene or the view) is taken on view 0 of the --time-scenes,
summed over the steps a preset takes: range fit + packing + march + blur for
depth only; the mesh layers' voxelization (once per bins setting; it does
not depend on the rays) + march + blur with mesh layers. References (1024
spp) are cached under OUT/../cache, shared with benchmarks/accuracy_suite.py.
Writes tune.json and tune.md to OUT.

--smoke: box_on_plane and room_corner at 32x24, view 0, 16 spp, today's presets' values only
(references cached under --out).
"""
import itertools
import os
import sys

import numpy as np
from tqdm import tqdm

from vsao_torch import render_gbuffer, score
from vsao_torch.bench import best_by, cached_reference, cross_validate, fixed, scene_folds
from vsao_torch.bench.harness import Benchmark
from vsao_torch.embree import EmbreeScene
from vsao_torch.methods.presets import PRESETS, OrientedPreset
from vsao_torch.methods.vsao import oriented_ao
from vsao_torch.scenes import scene_suite
from vsao_torch import kernels
from vsao_torch.voxel import fit_voxel_range, thickness_bins

VIEWS = (0, 1, 2)  # every view: whole scenes are held out, not views
#: A preset's time budget: today's preset's time plus this share, so a choice
#: does not trade the preset's speed for SSIM (fast stays fast).
BUDGET_SLACK = 0.10
DIRECTIONS = (4, 6, 8, 12, 16, 24)
STEPS = (4, 6, 8, 10, 16)  # 6, 10 and 16: today's presets
BINS_PER_RADIUS = (12, 24, 48)
#: --smoke: two scenes (two folds), one view, tiny; the grid is then today's presets' own values.
SMOKE = dict(width=32, height=24, spp=16, scenes=["box_on_plane", "room_corner"], time_scenes=["box_on_plane"],
             directions=[], steps=[], bins_per_radius=[])

#: The results' file stem (results/tune/tune.{json,md}, which the docs read), not the script's.
STEM = "tune"

bench = Benchmark("tune_presets", __doc__, repeats=3, budget_s=3.0, devices=("cpu",),
                  out=os.path.join(os.path.dirname(os.path.abspath(__file__)), "results", "tune"))
ap = bench.parser
ap.add_argument("--width", type=int, default=240, help="image width (default: %(default)s)")
ap.add_argument("--height", type=int, default=180, help="image height (default: %(default)s)")
ap.add_argument("--spp", type=int, default=1024, help="reference rays per pixel (default: %(default)s)")
ap.add_argument("--scenes", nargs="*", default=None, help="suite scenes (default: all)")
ap.add_argument("--time-scenes", nargs="*", default=["kiva_shelf", "city_block", "thin_chair"],
                help="scenes whose view 0 is timed (time depends on the setting, not the scene)")
ap.add_argument("--thickness", type=float, default=0.5, help="depth-only thickness, fraction of R")
ap.add_argument("--folds", type=int, default=4, help="folds of the hold-out by scene")
ap.add_argument("--directions", type=int, nargs="*", default=list(DIRECTIONS), help="grid (default: DIRECTIONS)")
ap.add_argument("--steps", type=int, nargs="*", default=list(STEPS), help="grid (default: STEPS)")
ap.add_argument("--bins-per-radius", type=int, nargs="*", default=list(BINS_PER_RADIUS),
                help="grid (default: BINS_PER_RADIUS)")
ap.add_argument("--modes", nargs="+", default=["depth", "mesh"], choices=["depth", "mesh"],
                help="depth-only voxels, mesh layers or both (default: both)")
ap.add_argument("--cache", default=None,
                help="reference cache (default: OUT/../cache, shared with accuracy_suite; with --smoke OUT/cache)")


def pareto(points):
    """The points no other point beats in both time (lower) and SSIM (higher), by time."""
    front, best = [], -1.0
    for p in sorted(points, key=lambda p: (p["ms"], -p["ssim"])):
        if p["ssim"] > best:
            front.append(p)
            best = p["ssim"]
    return front


def main(argv=None):
    a = bench.parse(argv)
    views = VIEWS
    if a.smoke:
        vars(a).update(SMOKE)
        views = VIEWS[:1]
    cache = a.cache or os.path.join(a.out if a.smoke else os.path.dirname(a.out), "cache")
    os.makedirs(cache, exist_ok=True)
    measure = bench.timing.measure
    suite = scene_suite(a.width, a.height, names=a.scenes or None)
    # Today's presets are always on the grid: each is the baseline of its choice.
    directions = sorted(set(a.directions) | {PRESETS[p].directions for p in ("fast", "balanced", "accurate")})
    steps_grid = sorted(set(a.steps) | {PRESETS[p].steps for p in ("fast", "balanced", "accurate")})
    bprs = sorted(set(a.bins_per_radius) | {PRESETS[p].bins_per_radius for p in ("fast", "balanced", "accurate")})
    grid = list(itertools.product(directions, steps_grid, bprs))
    names = [s[0] for s in suite]
    time_scenes = [n for n in a.time_scenes if n in names] or names[:1]
    rows = []
    bar = tqdm(total=len(suite) * len(views), desc="views", file=sys.stderr)
    for name, mesh, cams, radius in suite:
        escene = EmbreeScene(mesh)
        for v in views:
            cam = cams[v]
            gb = render_gbuffer(mesh, cam)
            ref, _ = cached_reference(cache, name, v, escene, cam, radius, a.spp)
            fg = gb.depth > 0
            d, n, K = gb.depth, gb.normals, gb.K
            timed = name in time_scenes and v == 0
            for bpr in bprs:
                near, far, bins = fit_voxel_range(d, radius, bpr)
                t_bins = thickness_bins(a.thickness * radius, near, far, bins)
                # As mesh_voxel_ao voxelizes: rasterized where the kernels serve, else Embree multi-hit.
                vox, vox_ms = None, 0.0
                if "mesh" in a.modes:
                    vox, vox_ms, _ = measure(lambda: kernels.voxelize_mesh(mesh, [cam], near, far, bins, solid=True,
                                                                           thickness_bins=t_bins))
                for dirs, steps in itertools.product(directions, steps_grid):
                    # depth only: the presets' thickness model (the extent, c of `balanced`); mesh layers:
                    # --thickness behind open surfaces, as mesh_voxel_ao packs them
                    cfg = OrientedPreset(directions=dirs, steps=steps, bins_per_radius=bpr,
                                         thickness_per_radius=a.thickness,
                                         thickness_per_extent=PRESETS["balanced"].thickness_per_extent)
                    run_d = lambda: oriented_ao(d, n, K, radius=radius, config=cfg)  # noqa: E731
                    run_m = lambda: oriented_ao(d, n, K, radius=radius, config=cfg, near=near, far=far,  # noqa: E731
                                                voxels=vox)
                    for mode, run, extra in [m for m in (("depth", run_d, 0.0), ("mesh", run_m, vox_ms))
                                             if m[0] in a.modes]:
                        if timed:
                            ao, ms, _ = measure(run)
                            ms += extra
                        else:
                            ao, ms = run(), float("nan")
                        rows.append(dict(scene=name, view=v, mode=mode, directions=dirs, steps=steps,
                                         bins_per_radius=bpr, ms=ms, **score(ao, ref, fg)))
            bar.update(1)
    bar.close()
    # Time per setting: mean over the timed views (it depends on the setting, not the scene).
    ms = {}
    for x in rows:
        if not np.isnan(x["ms"]):
            ms.setdefault((x["mode"], x["directions"], x["steps"], x["bins_per_radius"]), []).append(x["ms"])
    ms = {k: float(np.mean(v)) for k, v in ms.items()}
    key = lambda x: (x["mode"], x["directions"], x["steps"], x["bins_per_radius"])  # noqa: E731
    folds = scene_folds(names, min(a.folds, len(names)))
    table = []
    for mode in a.modes:
        for dirs, steps, bpr in grid:
            k = (mode, dirs, steps, bpr)
            r = [x for x in rows if key(x) == k]
            cv = cross_validate(rows, fixed(k), folds, key=key)
            table.append(dict(mode=mode, directions=dirs, steps=steps, bins_per_radius=bpr, ms=ms.get(k, float("nan")),
                              **{m: float(np.nanmean([x[m] for x in r])) for m in ("ssim", "mae", "contact_mae",
                                                                                   "gross")},
                              cv_mean=cv["mean"], cv_worst=cv["worst"]))
    choices = []
    for mode in a.modes:
        for name in ("fast", "balanced", "accurate"):
            c = PRESETS[name]
            today = (mode, c.directions, c.steps, c.bins_per_radius)
            budget = ms.get(today, float("nan")) * (1 + BUDGET_SLACK)
            rule = best_by(key, "ssim", allowed=lambda x, budget=budget: ms.get(key(x), np.inf) <= budget
                           and x["mode"] == mode)
            cv = cross_validate(rows, rule, folds, key=key)
            base = cross_validate(rows, fixed(today), folds, key=key)
            choices.append(dict(mode=mode, preset=name, budget_ms=budget, today=list(today), today_cv=base,
                                chosen_per_fold=[list(f["setting"]) for f in cv["folds"]], cv=cv,
                                chosen_on_all=list(rule(rows))))

    def cv_cells(cv):
        m, w = cv["mean"], cv["worst"]
        return (f"{m['ssim']:.4f} / {w['ssim']:.4f} | {m['mae']:.4f} / {w['mae']:.4f} | "
                f"{100 * m['gross']:.2f} / {100 * w['gross']:.2f} %")

    md = [f"Preset tuning on views {', '.join(map(str, views))} of {len(suite)} suite scenes, held out by "
          f"scene ({len(folds)} folds stratified by kind), {a.width}x{a.height}, {a.spp}-spp references. "
          "SSIM / MAE / > 0.5 off: mean over every scene and view (all), and cross-validated by scene: mean over "
          "folds / worst fold (held out). ms: view 0 of the time scenes.", ""]
    md += [f"- fold {i}: {', '.join(f)}" for i, f in enumerate(folds)] + [""]
    for mode in a.modes:
        pts = [t for t in table if t["mode"] == mode]
        md += [f"Pareto front, {mode} (SSIM over all scenes; held out: the setting fixed, scored per fold):", "",
               "| directions x steps, bins/R | ms | SSIM (all) | MAE (all) | SSIM held out | MAE held out "
               "| > 0.5 off held out |", "|---|---|---|---|---|---|---|"]
        md += [f"| {p['directions']}x{p['steps']}, {p['bins_per_radius']} | {p['ms']:.1f} | {p['ssim']:.4f} | "
               f"{p['mae']:.4f} | " + cv_cells(dict(mean=p["cv_mean"], worst=p["cv_worst"])) + " |"
               for p in pareto(pts)]
        md += ["", f"Presets, {mode}: best SSIM on the training folds within the preset's time budget "
               f"(today's time + {100 * BUDGET_SLACK:.0f} %), scored on the held-out fold:", "",
               "| preset | budget ms | today | today held out (SSIM / MAE / > 0.5 off) | rule held out | "
               "chosen per fold | chosen on all scenes |", "|---|---|---|---|---|---|---|"]
        for ch in (c for c in choices if c["mode"] == mode):
            fmt = lambda k: f"{k[1]}x{k[2]}, {k[3]}"  # noqa: E731
            md.append(f"| {ch['preset']} | {ch['budget_ms']:.1f} | {fmt(ch['today'])} | "
                      f"{cv_cells(ch['today_cv']).replace(' | ', ', ')} | {cv_cells(ch['cv']).replace(' | ', ', ')} | "
                      f"{'; '.join(fmt(k) for k in ch['chosen_per_fold'])} | {fmt(ch['chosen_on_all'])} |")
        md.append("")
    bench.write(dict(size=[a.width, a.height], spp=a.spp, views=list(views), folds=folds, budget_slack=BUDGET_SLACK,
                     scenes=names, rows=rows, table=table, choices=choices), "\n".join(md), stem=STEM)


if __name__ == "__main__":
    main()
