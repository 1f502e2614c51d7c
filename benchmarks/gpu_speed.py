"""VSAO on a CUDA device, synchronised (``torch.cuda.synchronize`` after every
run; medians of ``--repeats`` runs after a warm-up), at `balanced` settings:

- the built-in scene at 1920x1080, one frame;
- a batch of 16 views of it at 512x512 (one launch for the batch).

For each: the Triton march alone (``march_triton``, float32 and float64
compute) on voxels made on the device, and the whole ``voxel_ao`` frame
(range fit, voxelization, march, blur) through whatever path
``vsao_torch.kernels`` dispatches CUDA tensors to. The march's output is
compared with the CPU kernel (numba, bitwise the torch oracle) where numba
is installed. Targets (issue 10): 1920x1080 <= 5 ms, 16 x 512x512 <= 20 ms.

    python benchmarks/gpu_speed.py [--out benchmarks/results] [--repeats 20]

Without CUDA it says so and exits 0.
"""
import argparse
import json
import math
import os
import sys
import time

import torch

R = 1.0  # AO radius on the built-in scene (as benchmarks/kernels_speed.py)
TARGET_MS = {"1920x1080": 5.0, "16 x 512x512": 20.0}


def views():
    """(label, GBuffer on CPU) of the two workloads."""
    import vsao_torch as vs

    mesh, cam = vs.demo_scene(1920, 1080)
    out = [("1920x1080", vs.render_gbuffer(mesh, cam))]
    target = (-0.6, 0.5, -0.8)
    cams = []
    for k in range(16):  # azimuths across the room's open quadrant, two heights
        az = math.radians(15 + 60 * (k % 8) / 7)
        eye = (target[0] + 6.3 * math.cos(az), 2.0 + 1.5 * (k // 8), target[2] + 6.3 * math.sin(az))
        cams.append(vs.Camera.from_fov(512, 512, 55.0, vs.look_at(eye, target), znear=0.1, zfar=30.0))
    out.append(("16 x 512x512", vs.render_gbuffer(mesh, cams)))
    return out


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", default=os.path.join(os.path.dirname(__file__), "results"))
    ap.add_argument("--repeats", type=int, default=20)
    a = ap.parse_args()
    if not torch.cuda.is_available():
        print("gpu_speed: needs a CUDA device; none here, nothing measured")
        return
    import vsao_torch as vs
    from vsao_torch import kernels
    from vsao_torch.bench import machine_info, measure
    from vsao_torch.io import atomic_write_text
    from vsao_torch.kernels.march_triton import march_triton
    from vsao_torch.voxel import depth_bins, fit_voxel_range, pack_bins, thickness_bins

    dev = torch.device("cuda")
    p = vs.PRESETS["balanced"]
    rows = []
    for label, gb in views():
        g = gb.to(dev)
        near, far, bins = fit_voxel_range(g.depth, R, p.bins_per_radius)
        vox = pack_bins(depth_bins(g.depth, near, far, bins), bins, thickness_bins(0.5 * R, near, far, bins))
        args = (vox, near, far, g.depth, g.normals, g.K, R, p.directions, p.steps)
        row = dict(workload=label, foreground=int(torch.count_nonzero(g.depth > 0)), bins=bins)
        t = time.perf_counter()
        march_triton(*args)
        torch.cuda.synchronize()
        row["first_call_s"] = time.perf_counter() - t  # compiles, or loads triton's on-disk cache
        for name, dt in (("march_f32", torch.float32), ("march_f64", torch.float64)):
            out, row[f"{name}_ms"], _ = measure(lambda: march_triton(*args, dtype=dt), dev, a.repeats, budget_s=None)
            if name == "march_f32" and kernels.BACKEND == "numba":
                from vsao_torch.kernels.march_cpu import oriented_ao_numba

                want = oriented_ao_numba(*(x.cpu() if isinstance(x, torch.Tensor) else x for x in args))
                got = out.cpu()
                fg = ~torch.isnan(want)
                row["pixels_differing"] = float((got[fg] != want[fg]).float().mean())
                row["background_same"] = bool(torch.equal(torch.isnan(got), ~fg))
        row["kernels_serve_cuda"] = bool(kernels.available(dev, "march"))
        _, row["voxel_ao_ms"], _ = measure(lambda: vs.voxel_ao(g.depth, g.normals, g.K, radius=R, preset="balanced"),
                                           dev, a.repeats, budget_s=10.0)
        row["target_ms"] = TARGET_MS[label]
        rows.append(row)
        print(row, file=sys.stderr)
    machine = machine_info(dev)
    md = [f"Machine: {machine}.", "", f"`balanced` ({p.directions} directions x {p.steps} steps, "
          f"{p.bins_per_radius} bins per R), built-in scene, R = {R}; ms, synchronised, median of {a.repeats} "
          "after a warm-up. march: the Triton kernel alone; voxel_ao: the whole frame (range fit, voxels, march, "
          "blur) through the CUDA dispatch.", "",
          "| workload | foreground px | bins | march f32 | march f64 | voxel_ao | target | first call s | "
          "pixels differing from the CPU kernel |", "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        diff = f"{100 * r['pixels_differing']:.4f} %" if "pixels_differing" in r else "n/a (no numba)"
        md.append(f"| {r['workload']} | {r['foreground']} | {r['bins']} | {r['march_f32_ms']:.2f} | "
                  f"{r['march_f64_ms']:.2f} | {r['voxel_ao_ms']:.2f}{'' if r['kernels_serve_cuda'] else ' (torch)'} | "
                  f"<= {r['target_ms']:.0f} | {r['first_call_s']:.1f} | {diff} |")
    os.makedirs(a.out, exist_ok=True)
    atomic_write_text(os.path.join(a.out, "gpu_speed.json"), json.dumps(dict(machine=machine, rows=rows), indent=1))
    atomic_write_text(os.path.join(a.out, "gpu_speed.md"), "\n".join(md) + "\n")
    print("\n".join(md))


if __name__ == "__main__":
    main()
