"""The fused kernels against the oracles they replace, side by side in one
process with the same threads (medians after a warm-up):

- the oriented march: numba kernel vs the torch march, on the built-in scene
  at 320x240 and 640x480 for every oriented preset (outputs checked bitwise);
- mesh-layer voxelization: the rasterizer vs Embree multi-hit, on the demo
  scene and two suite meshes;
- first-call cost: a fresh process with an empty numba cache, and a second
  process that finds the cache.

    python benchmarks/kernels_speed.py [--out benchmarks/results] [--repeats 3]

--smoke: 32x24, ``fast`` only, the demo scene's mesh only, no first-call processes.
"""
import os
import subprocess
import sys
import tempfile

import torch

import vsao_torch as vs
from vsao_torch import kernels
from vsao_torch.bench.harness import Benchmark
from vsao_torch.embree import EmbreeScene
from vsao_torch.methods.vsao import march_voxels_torch
from vsao_torch.voxel import depth_bins, fit_voxel_range, pack_bins, thickness_bins, voxelize_mesh_embree

FIRST_CALL = ("import time, torch, vsao_torch as vs; m, c = vs.demo_scene(64, 48); g = vs.render_gbuffer(m, c); "
              "t = time.perf_counter(); vs.voxel_ao(g.depth, g.normals, g.K, radius=1.0, preset='fast'); "
              "a = time.perf_counter() - t; t = time.perf_counter(); "
              "vs.mesh_voxel_ao(m, c, g.depth, g.normals, g.K, 1.0, 'fast'); "
              "print(a, time.perf_counter() - t)")


def first_calls():
    """(march s, mesh voxelizer s) of the first call: cold cache, then warm, each a fresh process."""
    out = {}
    with tempfile.TemporaryDirectory() as cache:
        env = dict(os.environ, NUMBA_CACHE_DIR=cache)
        for label in ("cold", "warm"):
            r = subprocess.run([sys.executable, "-c", FIRST_CALL], capture_output=True, text=True, env=env, check=True)
            out[label] = [float(v) for v in r.stdout.split()]
    return out


bench = Benchmark("kernels_speed", __doc__, repeats=3, devices=("cpu",))


def main(argv=None):
    a = bench.parse(argv)
    if kernels.BACKEND != "numba":
        bench.nothing_measured("numba is not installed (or VSAO_KERNELS=torch); nothing to compare")
    measure = bench.timing.measure
    sizes = [(32, 24)] if a.smoke else [(320, 240), (640, 480)]
    presets = ("fast",) if a.smoke else ("fast", "balanced", "accurate")
    vw, vh = sizes[0] if a.smoke else (320, 240)
    rows = dict(march=[], meshvox=[], first_call=None if a.smoke else first_calls())
    for w, h in sizes:
        mesh, cam = vs.demo_scene(w, h)
        gb = vs.render_gbuffer(mesh, cam)
        for preset in presets:
            p = vs.PRESETS[preset]
            near, far, bins = fit_voxel_range(gb.depth, 1.0, p.bins_per_radius)
            vox = pack_bins(depth_bins(gb.depth, near, far, bins), bins, thickness_bins(0.5, near, far, bins))
            args = (vox, near, far, gb.depth, gb.normals, gb.K, 1.0, p.directions, p.steps)
            ref, t_torch, _ = measure(lambda: march_voxels_torch(*args))
            got, t_kernel, _ = measure(lambda: kernels.march(*args))
            same = bool(torch.equal(torch.nan_to_num(ref, 7.0), torch.nan_to_num(got, 7.0)))
            rows["march"].append(dict(size=f"{w}x{h}", preset=preset, torch_ms=t_torch, kernel_ms=t_kernel,
                                      speedup=t_torch / t_kernel, bitwise=same))
            print(rows["march"][-1], file=sys.stderr)
    views = [("demo", *vs.demo_scene(vw, vh), 1.0)]
    if not a.smoke:
        suite = {s[0]: s for s in vs.scene_suite(vw, vh)}
        views += [(n, suite[n][1], suite[n][2][2], suite[n][3]) for n in ("samurai_monastery", "kiva_shelf")]
    for name, mesh, cam, radius in views:
        gb = vs.render_gbuffer(mesh, cam)
        near, far, bins = fit_voxel_range(gb.depth, radius, vs.PRESETS["balanced"].bins_per_radius)
        t = thickness_bins(0.5 * radius, near, far, bins)
        scene = EmbreeScene(mesh)
        want, t_embree, _ = measure(lambda: voxelize_mesh_embree(scene, cam, near, far, bins, True, thickness_bins=t))
        got, t_raster, _ = measure(lambda: kernels.voxelize_mesh(mesh, cam, near, far, bins, True, t))
        rows["meshvox"].append(dict(view=f"{name} {vw}x{vh}", faces=len(vs.as_mesh(mesh).faces), embree_ms=t_embree,
                                    raster_ms=t_raster, speedup=t_embree / t_raster,
                                    columns_differ=float((want != got).any(1).float().mean())))
        print(rows["meshvox"][-1], file=sys.stderr)
    md = [f"{torch.get_num_threads()} torch threads (the kernels follow torch's count).", "",
          f"Oriented march (built-in scene, R = 1), ms, median of {a.repeats} after a warm-up:", "",
          bench.table(["size", "preset", "torch march", "numba kernel", "speed-up", "bitwise"],
                      [[r["size"], r["preset"], f"{r['torch_ms']:.1f}", f"{r['kernel_ms']:.1f}",
                        f"{r['speedup']:.1f}x", r["bitwise"]] for r in rows["march"]]),
          "", "Mesh-layer voxelization (balanced bins), ms:", "",
          bench.table(["view", "faces", "Embree multi-hit", "raster kernel", "speed-up", "pixel columns differing"],
                      [[r["view"], r["faces"], f"{r['embree_ms']:.0f}", f"{r['raster_ms']:.1f}",
                        f"{r['speedup']:.0f}x", f"{100 * r['columns_differ']:.2f} %"] for r in rows["meshvox"]])]
    fc = rows["first_call"]
    if fc:
        md += ["", f"First call in a fresh process (64x48): empty numba cache: march {fc['cold'][0]:.1f} s, mesh "
                   f"voxelizer {fc['cold'][1]:.1f} s; cache found: {fc['warm'][0]:.2f} s, {fc['warm'][1]:.2f} s."]
    bench.write(rows, "\n".join(md))


if __name__ == "__main__":
    main()
