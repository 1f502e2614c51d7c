"""Tune the oriented presets on the suite's tuning views (0 and 1 of every
scene; view 2 is never loaded): every (directions, steps, bins per R)
setting of a grid, depth only and with mesh layers -> mean SSIM, MAE and
time, and each mode's Pareto front, so that `fast`, `balanced` and
`accurate` can be set on it.

    python benchmarks/tune_presets.py [--out benchmarks/results/tune] [--width 240 --height 180] [--spp 1024]

Every setting is scored on every tuning view; time (median of 3 after a
warm-up; time depends on the setting far more than on the scene) is taken on
view 0 of the --time-scenes, summed over the steps a preset takes: range
fit + packing + march + blur for depth only; the mesh layers' voxelization (once per bins setting; it does not depend on the
rays) + march + blur with mesh layers. References (1024 spp) are cached under
OUT/../cache, shared with benchmarks/accuracy_suite.py. Writes tune.json and
tune.md to OUT.
"""
import argparse
import itertools
import json
import os
import sys

import numpy as np
from tqdm import tqdm

from vsao_torch import render_gbuffer, score
from vsao_torch.bench import cached_reference, machine_info
from vsao_torch.bench.timing import measure
from vsao_torch.embree import EmbreeScene
from vsao_torch.io import atomic_write_text
from vsao_torch.methods.presets import PRESETS, OrientedPreset
from vsao_torch.methods.vsao import oriented_ao
from vsao_torch.scenes import scene_suite
from vsao_torch import kernels
from vsao_torch.voxel import fit_voxel_range, thickness_bins

TUNING_VIEWS = (0, 1)
DIRECTIONS = (4, 6, 8, 12, 16, 24)
STEPS = (4, 6, 8, 10, 16)  # 6, 10 and 16: today's presets
BINS_PER_RADIUS = (12, 24, 48)


def pareto(points):
    """The points no other point beats in both time (lower) and SSIM (higher), by time."""
    front, best = [], -1.0
    for p in sorted(points, key=lambda p: (p["ms"], -p["ssim"])):
        if p["ssim"] > best:
            front.append(p)
            best = p["ssim"]
    return front


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", default=os.path.join(os.path.dirname(os.path.abspath(__file__)), "results", "tune"))
    ap.add_argument("--width", type=int, default=240)
    ap.add_argument("--height", type=int, default=180)
    ap.add_argument("--spp", type=int, default=1024)
    ap.add_argument("--scenes", nargs="*", default=None)
    ap.add_argument("--time-scenes", nargs="*", default=["kiva_shelf", "city_block", "thin_chair"],
                    help="scenes whose view 0 is timed (time depends on the setting, not the scene)")
    ap.add_argument("--thickness", type=float, default=0.5, help="depth-only thickness, fraction of R")
    a = ap.parse_args()
    cache = os.path.join(os.path.dirname(a.out), "cache")
    os.makedirs(cache, exist_ok=True)
    os.makedirs(a.out, exist_ok=True)
    suite = [s for s in scene_suite(a.width, a.height) if not a.scenes or s[0] in a.scenes]
    grid = list(itertools.product(DIRECTIONS, STEPS, BINS_PER_RADIUS))
    rows = []
    bar = tqdm(total=len(suite) * len(TUNING_VIEWS), desc="tuning views", file=sys.stderr)
    for name, mesh, cams, radius in suite:
        escene = EmbreeScene(mesh)
        for v in TUNING_VIEWS:
            cam = cams[v]
            gb = render_gbuffer(mesh, cam)
            ref, _ = cached_reference(cache, name, v, escene, cam, radius, a.spp)
            fg = gb.depth > 0
            d, n, K = gb.depth, gb.normals, gb.K
            timed = name in a.time_scenes and v == 0
            for bpr in BINS_PER_RADIUS:
                near, far, bins = fit_voxel_range(d, radius, bpr)
                t_bins = thickness_bins(a.thickness * radius, near, far, bins)
                # As mesh_voxel_ao voxelizes: rasterized where the kernels serve, else Embree multi-hit.
                vox, vox_ms, _ = measure(
                    lambda: kernels.voxelize_mesh(mesh, [cam], near, far, bins, solid=True, thickness_bins=t_bins), repeats=3)
                for dirs, steps in itertools.product(DIRECTIONS, STEPS):
                    cfg = OrientedPreset(directions=dirs, steps=steps, bins_per_radius=bpr,
                                         thickness_per_radius=a.thickness)
                    run_d = lambda: oriented_ao(d, n, K, radius=radius, config=cfg)  # noqa: E731
                    run_m = lambda: oriented_ao(d, n, K, radius=radius, config=cfg, near=near, far=far,  # noqa: E731
                                                voxels=vox)
                    for mode, run, extra in (("depth", run_d, 0.0), ("mesh", run_m, vox_ms)):
                        if timed:
                            ao, ms, _ = measure(run, repeats=3)
                            ms += extra
                        else:
                            ao, ms = run(), float("nan")
                        rows.append(dict(scene=name, view=v, mode=mode, directions=dirs, steps=steps,
                                         bins_per_radius=bpr, ms=ms, **score(ao, ref, fg)))
            bar.update(1)
    bar.close()
    table = []
    for mode in ("depth", "mesh"):
        for dirs, steps, bpr in grid:
            r = [x for x in rows if x["mode"] == mode and (x["directions"], x["steps"], x["bins_per_radius"])
                 == (dirs, steps, bpr)]
            table.append(dict(mode=mode, directions=dirs, steps=steps, bins_per_radius=bpr,
                              **{k: float(np.nanmean([x[k] for x in r])) for k in ("ssim", "mae", "contact_mae",
                                                                                    "ms")}))
    machine = machine_info()
    atomic_write_text(os.path.join(a.out, "tune.json"), json.dumps(
        dict(machine=machine, size=[a.width, a.height], spp=a.spp, views=list(TUNING_VIEWS),
             scenes=[s[0] for s in suite], rows=rows, table=table), indent=1))
    md = [f"Preset tuning on views {TUNING_VIEWS} of {len(suite)} suite scenes, {a.width}x{a.height}, "
          f"{a.spp}-spp references; {machine}. Means over views.", ""]
    for mode in ("depth", "mesh"):
        pts = [t for t in table if t["mode"] == mode]
        md += [f"Pareto front, {mode}:", "", "| directions x steps, bins/R | SSIM | MAE | contact MAE | ms |",
               "|---|---|---|---|---|"]
        md += [f"| {p['directions']}x{p['steps']}, {p['bins_per_radius']} | {p['ssim']:.4f} | {p['mae']:.4f} | "
               f"{p['contact_mae']:.4f} | {p['ms']:.1f} |" for p in pareto(pts)]
        md += ["", f"Today's presets, {mode}:", "", "| preset | SSIM | MAE | ms |", "|---|---|---|---|"]
        for name in ("fast", "balanced", "accurate"):
            c = PRESETS[name]
            hit = [p for p in pts if (p["directions"], p["steps"], p["bins_per_radius"]) ==
                   (c.directions, c.steps, c.bins_per_radius)]
            md += [f"| {name} | {p['ssim']:.4f} | {p['mae']:.4f} | {p['ms']:.1f} |" for p in hit]
        md.append("")
    atomic_write_text(os.path.join(a.out, "tune.md"), "\n".join(md) + "\n")
    print("\n".join(md))


if __name__ == "__main__":
    main()
