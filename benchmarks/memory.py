"""Working memory and cost against radius of VSAO, per pixel.

    python benchmarks/memory.py [--out benchmarks/results] [--size 640x480]

1. Peak extra memory of `voxel_ao` (depth only) and `mesh_voxel_ao` per
   preset at 128 bins, in bytes per pixel of the image beyond the inputs
   (depth, normals, K), and of each stage alone (range fit, bin indices,
   packing, march, blur). CPU peak = resident set above its level before the
   run, sampled every ms after returning freed heap pages (as the cost study).
2. Time (median of 3 after a warm-up) and peak memory of `balanced` from R / 4
   to 4 R (R = 1 on the built-in scene), bins fitted to R as the preset does.

Writes memory.json and memory.md to OUT.
"""
import argparse
import json
import os

import vsao_torch as vs
from vsao_torch.bench import machine_info
from vsao_torch.bench.timing import measure, peak_memory
from vsao_torch.io import atomic_write_text
from vsao_torch.methods.screen import edge_aware_blur
from vsao_torch.methods.vsao import march_voxels
from vsao_torch.voxel import depth_bins, fit_voxel_range, pack_bins

RADIUS_SCALES = (0.25, 0.5, 1.0, 2.0, 4.0)


def _bpx(fn, px):
    fn()  # warm (compiles)
    return min(peak_memory(fn) for _ in range(3)) * 2**20 / px


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", default=os.path.join(os.path.dirname(os.path.abspath(__file__)), "results"))
    ap.add_argument("--size", default="640x480")
    a = ap.parse_args()
    w, h = map(int, a.size.split("x"))
    mesh, cam = vs.demo_scene(w, h)
    gb = vs.render_gbuffer(mesh, cam)
    d, n, K = gb.depth, gb.normals, gb.K
    px = w * h
    rows = []
    for p in ("fast", "balanced", "accurate"):
        rows.append(dict(what=f"voxel_ao {p}, 128 bins",
                         bytes_per_px=_bpx(lambda: vs.voxel_ao(d, n, K, radius=1.0, preset=p, bins=128), px)))
    for p in ("fast", "balanced", "accurate"):
        rows.append(dict(what=f"mesh_voxel_ao {p} (bins fitted)",
                         bytes_per_px=_bpx(lambda: vs.mesh_voxel_ao(mesh, cam, d, n, K, 1.0, p), px)))
    cfg = vs.PRESETS["balanced"]
    near, far, _ = fit_voxel_range(d, 1.0, cfg.bins_per_radius)
    k = depth_bins(d, near, far, 128)
    vox = pack_bins(k, 128, 4)
    ao = march_voxels(vox, near, far, d, n, K, 1.0, cfg.directions, cfg.steps)
    for what, fn in (("range fit", lambda: fit_voxel_range(d, 1.0, cfg.bins_per_radius)),
                     ("bin indices", lambda: depth_bins(d, near, far, 128)),
                     ("packing, 128 bins", lambda: pack_bins(k, 128, 4)),
                     ("march, balanced", lambda: march_voxels(vox, near, far, d, n, K, 1.0, cfg.directions,
                                                              cfg.steps)),
                     ("blur", lambda: edge_aware_blur(ao, d, n, 1.0))):
        rows.append(dict(what=f"stage: {what}", bytes_per_px=_bpx(fn, px)))
    radius_rows = []
    for s in RADIUS_SCALES:
        bins = fit_voxel_range(d, s, cfg.bins_per_radius)[2]
        for mode, fn in (("depth", lambda: vs.voxel_ao(d, n, K, radius=s, preset="balanced")),
                         ("mesh", lambda: vs.mesh_voxel_ao(mesh, cam, d, n, K, s, "balanced"))):
            _, ms, _ = measure(fn, repeats=3, budget_s=None)
            radius_rows.append(dict(radius=s, mode=mode, bins=bins, ms=ms, bytes_per_px=_bpx(fn, px)))
    machine = machine_info()
    fg = int((d > 0).sum())
    atomic_write_text(os.path.join(a.out, "memory.json"), json.dumps(
        dict(machine=machine, size=[w, h], fg_px=fg, rows=rows, radius=radius_rows), indent=1))
    md = [f"Built-in scene {w}x{h} ({fg} foreground px), R = 1; {machine}.", "",
          "Peak extra memory, bytes per image pixel, beyond the inputs:", "", "| what | bytes / px |", "|---|---|"]
    md += [f"| {r['what']} | {r['bytes_per_px']:.1f} |" for r in rows]
    md += ["", "`balanced` against the radius (bins fitted to R): ms (median of 3) / bytes per px", "",
           "| R | bins | depth only | mesh layers |", "|---|---|---|---|"]
    for s in RADIUS_SCALES:
        r = {x["mode"]: x for x in radius_rows if x["radius"] == s}
        md.append(f"| {s:g} | {r['depth']['bins']} | {r['depth']['ms']:.0f} / {r['depth']['bytes_per_px']:.0f} | "
                  f"{r['mesh']['ms']:.0f} / {r['mesh']['bytes_per_px']:.0f} |")
    atomic_write_text(os.path.join(a.out, "memory.md"), "\n".join(md) + "\n")
    print("\n".join(md))


if __name__ == "__main__":
    main()
