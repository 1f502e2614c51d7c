"""The pyramid traversal study (issue 10, Build 2): steps / dda / pyramid on
a few suite scenes at small size, for R from 0.25 to 4 scene units, against
the Embree reference (1024 spp, cached) -> SSIM, MAE, contact MAE, cells
(or samples) per ray, time.

    python benchmarks/pyramid.py [--out benchmarks/results] [--width 160 --height 120] [--scenes ...]
                                 [--radii 0.25 0.5 1 2 4] [--view 0]

Every method marches the same rays of the `balanced` preset (8 directions,
bins of R / 48, thickness 0.5 R for depth only; mesh layers from the
rasterizing voxelizer as ``mesh_voxel_ao`` makes them), then the preset's
edge-aware blur. ``steps``: the preset's 16 steps (numba kernel, bitwise
its torch oracle; its oracle timed too). ``dda``: the exact column
traversal, its torch oracle (run as the pyramid traversal capped at level
0, bitwise the same, which counts its cells) and its numba kernel.
``pyramid``: :func:`~vsao_torch.methods.pyramid.pyramid_rays`, the same
hits (asserted ray by ray) in fewer tests, and its numba kernel (asserted
bitwise). Oracle times are one run each, kernel times the median of
:data:`KERNEL_REPEATS` after a warm-up, the three kernels timed one after
the other in one process on a shared 2-core machine: noisy, compare within
a row.

Writes pyramid.json and pyramid.md under OUT; references are cached under
OUT/cache (shared with the other benchmarks).

--smoke: room_corner at 32x24, R = 1, depth only, 16-spp reference.
"""
from __future__ import annotations

import math
import os
import statistics
import sys
import time

import torch

from vsao_torch import kernels, render_gbuffer, score, voxel_ao
from vsao_torch.bench import cached_reference
from vsao_torch.bench.harness import Benchmark
from vsao_torch.embree import EmbreeScene
from vsao_torch.methods.presets import PRESETS
from vsao_torch.methods.pyramid import pyramid_rays
from vsao_torch.methods.screen import edge_aware_blur, finish
from vsao_torch.methods.vsao import march_voxels, march_voxels_torch
from vsao_torch.scenes import scene_suite
from vsao_torch.voxel import depth_bins, fit_voxel_range, pack_bins, thickness_bins, voxelize_mesh_embree

SCENES = ("room_corner", "box_on_plane", "thin_chair", "kiva_shelf")
RADII = (0.25, 0.5, 1.0, 2.0, 4.0)
PRESET = PRESETS["balanced"]
KERNEL_REPEATS = 5  # timed kernel runs per method (each 10-100 ms here): a median that a busy core moves less
#: --smoke: one scene, one radius, tiny, a low-spp reference.
SMOKE = dict(width=32, height=24, scenes=["room_corner"], radii=[1.0], modes=["depth"], spp=16)

bench = Benchmark("pyramid", __doc__, repeats=KERNEL_REPEATS, devices=("cpu",))
bench.parser.add_argument("--width", type=int, default=160, help="image width (default: %(default)s)")
bench.parser.add_argument("--height", type=int, default=120, help="image height (default: %(default)s)")
bench.parser.add_argument("--scenes", nargs="*", default=list(SCENES), help="suite scenes (default: %(default)s)")
bench.parser.add_argument("--radii", nargs="*", type=float, default=list(RADII), help="R (default: %(default)s)")
bench.parser.add_argument("--modes", nargs="*", default=["depth", "mesh"], choices=["depth", "mesh"],
                          help="depth-only voxels, mesh layers or both (default: both)")
bench.parser.add_argument("--view", type=int, default=0,
                          help="a tuning view: the study decides a preset (default: %(default)s)")
bench.parser.add_argument("--spp", type=int, default=1024, help="reference rays per pixel (default: %(default)s)")


def make_voxels(mode, mesh, cam, gb, radius):
    """(voxels, near, far) as the balanced preset makes them, depth only or from every mesh layer."""
    near, far, bins = fit_voxel_range(gb.depth, radius, PRESET.bins_per_radius)
    t = thickness_bins(PRESET.thickness_per_radius * radius, near, far, bins)
    if mode == "depth":
        return pack_bins(depth_bins(gb.depth, near, far, bins), bins, t), near, far
    if kernels.BACKEND == "numba":
        return kernels.voxelize_mesh(mesh, [cam], near, far, bins, solid=True, thickness_bins=t), near, far
    return voxelize_mesh_embree(mesh, [cam], near, far, bins, solid=True, thickness_bins=t), near, far


def run_case(mode, mesh, cam, gb, radius, ref, measure):
    """Rows (one per method) of one scene, mode and radius; ``measure``: the kernels' timer (Timing.measure)."""
    vox, near, far = make_voxels(mode, mesh, cam, gb, radius)
    args = (vox, near, far, gb.depth, gb.normals, gb.K, radius, PRESET.directions)
    fg = gb.depth > 0
    fg_rays = fg.expand(-1, PRESET.directions, -1, -1)
    rows = []

    def row(method, raw, cells, oracle_ms, kernel_ms=None, **extra):
        ao = finish(edge_aware_blur(raw, gb.depth, gb.normals, radius), gb.depth)
        rows.append(dict(method=method, cells_per_ray=cells, oracle_ms=oracle_ms, kernel_ms=kernel_ms,
                         raw_mean=float(raw[fg].mean()), **score(ao, ref, fg), **extra))
        return ao

    steps_k, k_ms, _ = measure(lambda: kernels.march(*args, PRESET.steps))
    t = time.perf_counter()
    steps_o = march_voxels_torch(*args, PRESET.steps)
    o_ms = (time.perf_counter() - t) * 1e3
    assert torch.equal(steps_k[fg], steps_o[fg]), "steps kernel != oracle"
    ao = row("steps", steps_k, float(PRESET.steps), o_ms, k_ms)
    if mode == "depth":  # the study's voxels and rays are the preset's own
        assert torch.equal(ao, voxel_ao(gb.depth, gb.normals, gb.K, radius=radius, preset="balanced"))
    t = time.perf_counter()
    dda = pyramid_rays(*args, max_level=0)
    o_ms = (time.perf_counter() - t) * 1e3
    dda_k, k_ms, _ = measure(lambda: kernels.march(*args, 1, traversal="dda"))
    assert torch.equal(dda_k[fg], dda.ao[fg]), "dda kernel != the pyramid capped at level 0"
    dda_cells = float(dda.cells[fg_rays].double().mean())
    row("dda", dda.ao, dda_cells, o_ms, k_ms)
    t = time.perf_counter()
    p = pyramid_rays(*args)
    o_ms = (time.perf_counter() - t) * 1e3
    assert torch.equal(p.hit, dda.hit), "the pyramid's hits are not the dda's"
    # through the public dispatch: the time includes building the levels
    pyr_k, k_ms, _ = measure(lambda: march_voxels(*args, 1, traversal="pyramid"))
    assert torch.equal(pyr_k[fg], p.ao[fg]), "pyramid kernel != its oracle"
    row("pyramid", p.ao, float(p.cells[fg_rays].double().mean()), o_ms, k_ms)
    return rows


def mean(rows, key):
    vals = [r[key] for r in rows if r[key] is not None and not (isinstance(r[key], float) and math.isnan(r[key]))]
    return statistics.fmean(vals) if vals else float("nan")


def markdown(rows, meta):
    """The study's report (the harness heads it with the machine, date and command)."""
    methods = list(dict.fromkeys(r["method"] for r in rows))
    lines = ["# Pyramid traversal study (issue 10, Build 2)", "",
             f"{meta['size']}, view {meta['view']} of "
             f"{', '.join(meta['scenes'])}; reference Embree {meta['ref_spp']} spp; the `balanced` rays "
             f"({PRESET.directions} directions, bins R / {PRESET.bins_per_radius}) and blur for every method. "
             f"Run time {meta['run_s']:.0f} s.", "",
             "Means over the scenes. `cells/ray`: cells (or steps) a ray tests before it stops; the pyramid's "
             "hits are the DDA's, ray by ray (asserted), so its scores are the DDA's. Oracle ms: torch, one run, "
             "on a shared machine (noisy; the torch loops' cost is mostly per iteration, not per cell); kernel "
             f"ms: numba ({meta.get('threads', '?')} threads), median of {meta['repeats']} after a warm-up, "
             "the three kernels one after the other (bitwise their oracles, asserted).", "",
             "An earlier design, measured with this script and dropped: a conservative pyramid that never "
             "descends (a cell at distance t at most t / cone across, capped by the clearance above the ray's "
             "tangent plane). It over-occludes: mesh layers, R = 4, cone 4: SSIM 0.917, MAE 0.052, 21 cells/ray; "
             "cone 8: 0.924, 0.040, 32 (dda 0.927, 0.034, 79; steps 0.921, 0.045, 16), below the step march "
             "at every R for depth only.", "",
             "At equal SSIM the step march stays cheaper (mesh layers, R = 4, kernel ms, a separate run of the "
             "same scenes, 2 threads): the pyramid at 8 / 12 directions scores 0.927 / 0.934 SSIM (MAE 0.034 / "
             "0.033) in 28 / 36 ms; steps at 12 directions x 16 steps 0.929 (MAE 0.045) in 12 ms, at 8 x 32 "
             "0.933 (MAE 0.033) in 14 ms. R = 2: pyramid 8 / 12 directions 0.953 / 0.957 in 24 / 37 ms; "
             "steps 8 x 16 0.956 in 10 ms.", ""]
    for mode in ("depth", "mesh"):
        sub = [r for r in rows if r["mode"] == mode]
        if not sub:
            continue
        lines += [f"## {'Depth only' if mode == 'depth' else 'Mesh layers'}", "",
                  "| R | method | SSIM | MAE | contact MAE | cells/ray | oracle ms | kernel ms |",
                  "|---|---|---|---|---|---|---|---|"]
        for R in meta["radii"]:
            for m in methods:
                rs = [r for r in sub if r["radius"] == R and r["method"] == m]
                if not rs:
                    continue
                k = mean(rs, "kernel_ms")
                lines.append(f"| {R:g} | {m} | {mean(rs, 'ssim'):.4f} | {mean(rs, 'mae'):.4f} | "
                             f"{mean(rs, 'contact_mae'):.4f} | {mean(rs, 'cells_per_ray'):.1f} | "
                             f"{mean(rs, 'oracle_ms'):.0f} | {'' if math.isnan(k) else f'{k:.0f}'} |")
        lines.append("")
    lines += ["## Per scene", "", "| mode | scene | R | method | SSIM | MAE | cells/ray |", "|---|---|---|---|---|---|---|"]
    lines += [f"| {r['mode']} | {r['scene']} | {r['radius']:g} | {r['method']} | {r['ssim']:.4f} | {r['mae']:.4f} | "
              f"{r['cells_per_ray']:.1f} |" for r in rows]
    return "\n".join(lines)


def _threads():
    if kernels.BACKEND != "numba":
        return None
    from vsao_torch.kernels.threads import num_threads

    return num_threads()


def main(argv=None):
    a = bench.parse(argv)
    if a.smoke:
        vars(a).update(SMOKE)
    start = time.perf_counter()
    suite = {s[0]: s for s in scene_suite(a.width, a.height, names=a.scenes)}
    cache = os.path.join(a.out, "cache")
    os.makedirs(cache, exist_ok=True)
    meta = dict(size=f"{a.width}x{a.height}", view=a.view, scenes=a.scenes, radii=a.radii, ref_spp=a.spp,
                preset="balanced", backend=kernels.BACKEND, threads=_threads(), repeats=a.repeats)
    rows = []
    for name in a.scenes:
        _, mesh, cams, _ = suite[name]
        cam = cams[a.view]
        escene = EmbreeScene(mesh)
        gb = render_gbuffer(mesh, cam)
        for R in a.radii:
            ref, _ = cached_reference(cache, name, a.view, escene, cam, R, a.spp)
            for mode in a.modes:
                for r in run_case(mode, mesh, cam, gb, R, ref, bench.timing.measure):
                    rows.append(dict(scene=name, mode=mode, radius=R, **r))
                    print(f"{name} {mode} R={R:g} {r['method']}: ssim {r['ssim']:.4f} mae {r['mae']:.4f} "
                          f"cells {r['cells_per_ray']:.1f} oracle {r['oracle_ms']:.0f} ms", file=sys.stderr, flush=True)
        # after every scene: an interrupted run keeps what it finished
        meta["run_s"] = time.perf_counter() - start
        bench.write(dict(meta, rows=rows), markdown(rows, meta))
    return 0


if __name__ == "__main__":
    sys.exit(main())
