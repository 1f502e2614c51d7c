"""VSAO on a CUDA device against issue 10's GPU targets, per stage, with the
CUDA results checked against the CPU's in the same run.

Workloads, `balanced` settings, the built-in scene, R = 1:

- 1920x1080, one frame (target: the whole frame <= 5 ms, synchronised);
- a batch of 16 views at 512x512, one call (target <= 20 ms);
- for both, without a target: the mesh's layers voxelized on the device
  (``meshvox_triton``, with the columns that differ from the CPU kernel),
  ``mesh_voxel_ao`` whole, and the soft path's forward + backward.

For each: every stage of a depth-only frame alone, in ``oriented_ao``'s
order, on the previous stage's output (range fit, bin indices, packing with
the thickness, the march in float32 and float64 compute, the blur, finish),
the poster's box count, and the whole ``voxel_ao`` frame through the CUDA
dispatch; ms synchronised (``torch.cuda.synchronize`` after every run),
medians of ``--repeats`` runs after a warm-up. Also: the first frame's time
in this process (triton compiles, or loads its on-disk cache), the host
synchronisations one frame makes (``torch.cuda.set_sync_debug_mode``), and
each stage's agreement with the CPU (numba kernels, bitwise the torch
oracles): packing and box counts bitwise, the march's pixels differing by a
ray, the blur's largest difference on the same input, the whole frame's.

    python benchmarks/gpu_speed.py [--out benchmarks/results] [--repeats 20]

Without a CUDA device it exits with status 1 and says so, writing nothing
(--smoke: writes a result saying nothing was measured and exits 0). About a
minute on one GPU (most of it renders, compiles and the CPU frames).

--smoke: one 64x48 frame and a batch of 2 views at 32x32, no targets.
"""
import json
import math
import sys
import time
import warnings

import torch

from vsao_torch.bench.harness import Benchmark

R = 1.0  # AO radius on the built-in scene (as benchmarks/kernels_speed.py)
TARGET_MS = {"1920x1080": 5.0, "16 x 512x512": 20.0}
#: As tests/test_kernels_triton_stages.py: a frame pixel "differs" past the float32 blur's tolerance.
BLUR_F32_ATOL = 2e-6

bench = Benchmark("gpu_speed", __doc__, repeats=20, device="cuda")


def views(smoke=False):
    """(label, mesh, GBuffer on CPU) of the two workloads (--smoke: tiny ones)."""
    import vsao_torch as vs

    (fw, fh), n, size = ((64, 48), 2, 32) if smoke else ((1920, 1080), 16, 512)
    mesh, cam = vs.demo_scene(fw, fh)
    out = [(f"{fw}x{fh}", mesh, vs.render_gbuffer(mesh, cam))]
    target = (-0.6, 0.5, -0.8)
    cams = []
    for k in range(n):  # azimuths across the room's open quadrant, two heights
        az = math.radians(15 + 60 * (k % 8) / 7)
        eye = (target[0] + 6.3 * math.cos(az), 2.0 + 1.5 * (k // 8), target[2] + 6.3 * math.sin(az))
        cams.append(vs.Camera.from_fov(size, size, 55.0, vs.look_at(eye, target), znear=0.1, zfar=30.0))
    out.append((f"{n} x {size}x{size}", mesh, vs.render_gbuffer(mesh, cams)))
    return out


def host_syncs(fn) -> int:
    """Host synchronisations one call of ``fn`` makes (reads of device values: .tolist(), ``if tensor``)."""
    torch.cuda.synchronize()
    torch.cuda.set_sync_debug_mode("warn")
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            fn()
    finally:
        torch.cuda.set_sync_debug_mode("default")
    return sum("synchroniz" in str(w.message) for w in caught)


class Frame:
    """The stages of a depth-only oriented frame (as ``methods.vsao.oriented_ao``), each a
    method on the previous one's output, on one device. The batch takes its widest bin count
    (``voxel_ao`` splits a batch by bin count; ``bin_counts`` says how many there are)."""

    def __init__(self, g, p):
        self.g, self.p = g, p

    def fit(self):
        from vsao_torch.voxel import fit_voxel_range

        near, far, bins = fit_voxel_range(self.g.depth, R, self.p.bins_per_radius, by_image=True)
        self.bin_counts = len(set(bins))
        return near, far, max(bins)

    def bins(self, near, far, bins):
        from vsao_torch.voxel import depth_bins

        return depth_bins(self.g.depth, near, far, bins)

    def pack(self, k, near, far, bins):
        from vsao_torch.voxel import pack_bins, thickness_bins

        # each image's thickness in its own bins, read on the device
        return pack_bins(k, bins, thickness_bins(self.p.thickness_per_radius * R, near, far, bins, by_image=True))

    def march(self, vox, near, far, dtype=torch.float32):
        """The dispatch's march (CUDA: Triton, float32; CPU: numba); ``dtype=torch.float64``: Triton's float64."""
        from vsao_torch import kernels
        from vsao_torch.kernels.march_triton import march_triton

        g, p = self.g, self.p
        args = (vox, near, far, g.depth, g.normals, g.K, R, p.directions, p.steps)
        return march_triton(*args, dtype=dtype) if dtype != torch.float32 else kernels.march(*args)

    def blur(self, ao):
        from vsao_torch.methods.screen import edge_aware_blur

        return edge_aware_blur(ao, self.g.depth, self.g.normals, R)

    def finish(self, ao):
        from vsao_torch.methods.screen import finish

        return finish(ao, self.g.depth)

    def box_counts(self, near, far):
        from vsao_torch.methods.poster import box_counts
        from vsao_torch.voxel import depth_bins, pack_bins

        k = depth_bins(self.g.depth, near, far, 128)
        return box_counts(pack_bins(k, 128, None), k, (7, 33))

    def run(self):
        """Every stage once: {stage: output}."""
        out = {"fit": self.fit()}
        near, far, bins = out["fit"]
        out["bins"] = self.bins(near, far, bins)
        out["pack"] = self.pack(out["bins"], near, far, bins)
        out["march"] = self.march(out["pack"], near, far)
        out["blur"] = self.blur(out["march"])
        out["finish"] = self.finish(out["blur"])
        out["box_counts"] = self.box_counts(near, far)
        return out


def agreement(cuda: dict, cpu: dict, cpu_frame: Frame, directions: int) -> dict:
    """How each CUDA stage's output compares with the CPU's."""
    from vsao_torch.methods.screen import edge_aware_blur

    a = {}
    (n_c, f_c, b_c), (n_h, f_h, b_h) = cuda["fit"], cpu["fit"]
    a["fit_same"] = bool(b_c == b_h and torch.equal(n_c.cpu(), n_h) and torch.equal(f_c.cpu(), f_h))
    a["bins_same"] = bool(torch.equal(cuda["bins"].cpu(), cpu["bins"]))
    a["pack_same"] = bool(torch.equal(cuda["pack"].cpu(), cpu["pack"]))
    a["box_counts_same"] = all(torch.equal(x.cpu(), y) for x, y in zip(cuda["box_counts"], cpu["box_counts"]))
    got, want = cuda["march"].cpu(), cpu["march"]
    fg = ~torch.isnan(want)
    a["march_background_same"] = bool(torch.equal(torch.isnan(got), ~fg))
    rays = ((got - want)[fg].abs() * directions).round()
    a["march_pixels_differing"] = float((rays > 0).double().mean())
    a["march_max_rays"] = float(rays.max()) if fg.any() else 0.0
    # the blur on one input (the CPU march's): the CUDA kernel's float32 against the CPU's float64
    g = cpu_frame.g
    blur_c = edge_aware_blur(want.cuda(), g.depth.cuda(), g.normals.cuda(), R).cpu()
    fin = torch.isfinite(cpu["blur"])
    a["blur_nan_same"] = bool(torch.equal(torch.isnan(blur_c), torch.isnan(cpu["blur"])))
    a["blur_max_abs"] = float((blur_c - cpu["blur"])[fin].abs().max())
    d = (cuda["finish"].cpu().double() - cpu["finish"].double()).abs()
    a["frame_max_abs"] = float(d.max())
    a["frame_pixels_differing"] = float((d > BLUR_F32_ATOL).double().mean())
    return a


def main(argv=None):
    a = bench.parse(argv)
    if not str(a.device).startswith("cuda"):
        bench.parser.error(f"--device {a.device}: gpu_speed measures a CUDA device (e.g. --device cuda)")
    if not torch.cuda.is_available():
        bench.nothing_measured("no CUDA device (torch.cuda.is_available() is False)")
    import vsao_torch as vs
    from vsao_torch import kernels

    measure = bench.timing.measure
    dev = torch.device(a.device)
    p = vs.PRESETS["balanced"]
    rows = []
    for label, mesh, gb in views(a.smoke):
        g = gb.to(dev)
        frame = Frame(g, p)

        def voxel_ao():
            return vs.voxel_ao(g.depth, g.normals, g.K, radius=R, preset="balanced")

        row = dict(workload=label, foreground=int(torch.count_nonzero(g.depth > 0)),
                   served=[s for s in kernels.CUDA_KERNELS if kernels.available(dev, s)])
        t = time.perf_counter()
        voxel_ao()
        torch.cuda.synchronize()
        row["first_frame_s"] = time.perf_counter() - t  # triton compiles, or loads its on-disk cache
        row["host_syncs"] = host_syncs(voxel_ao)
        _, row["voxel_ao_ms"], _ = measure(voxel_ao)
        out = frame.run()
        row["bins"], row["bin_counts"] = out["fit"][2], frame.bin_counts
        near, far, bins = out["fit"]
        ms = {}
        for name, fn in (("fit", frame.fit), ("bins", lambda: frame.bins(near, far, bins)),
                         ("pack", lambda: frame.pack(out["bins"], near, far, bins)),
                         ("march_f32", lambda: frame.march(out["pack"], near, far)),
                         ("march_f64", lambda: frame.march(out["pack"], near, far, torch.float64)),
                         ("blur", lambda: frame.blur(out["march"])), ("finish", lambda: frame.finish(out["blur"])),
                         ("box_counts", lambda: frame.box_counts(near, far))):
            _, ms[name], _ = measure(fn)
        row["stage_ms"] = ms
        row["stages_sum_ms"] = sum(v for k, v in ms.items() if k not in ("march_f64", "box_counts"))
        cpu_frame = Frame(gb, p)
        t = time.perf_counter()
        cpu_out = cpu_frame.run()
        row["cpu_frame_s"] = time.perf_counter() - t  # one run, numba compile included on a cold cache
        row["agreement"] = agreement(out, cpu_out, cpu_frame, p.directions)
        # Mesh layers on the device (meshvox_triton) and the soft path's forward + backward: no target,
        # measured so that the README can say what they cost.
        fit_near, fit_far, fit_bins = vs.fit_voxel_range(g.depth, R, p.bins_per_radius)
        vox_cuda = kernels.voxelize_mesh(mesh, g.cameras, fit_near, fit_far, fit_bins, solid=True)
        vox_cpu = kernels.voxelize_mesh(mesh, gb.cameras, fit_near.cpu(), fit_far.cpu(), fit_bins, solid=True)
        row["voxelize_mesh_columns_differing"] = float((vox_cuda.cpu() != vox_cpu).any(1).float().mean())
        _, row["voxelize_mesh_ms"], _ = measure(
            lambda: kernels.voxelize_mesh(mesh, g.cameras, fit_near, fit_far, fit_bins, solid=True))
        _, row["mesh_voxel_ao_ms"], _ = measure(
            lambda: vs.mesh_voxel_ao(mesh, g.cameras, g.depth, g.normals, g.K, R, "balanced"))
        d = g.depth.clone().requires_grad_(True)
        _, row["soft_forward_backward_ms"], _ = bench.timing._replace(repeats=max(1, a.repeats // 4)).measure(
            lambda: vs.voxel_ao(d, g.normals, g.K, radius=R, preset="balanced", differentiable="soft").sum().backward())
        row["target_ms"] = TARGET_MS.get(label)  # None: a --smoke workload, no target
        row["met"] = None if row["target_ms"] is None else row["voxel_ao_ms"] <= row["target_ms"]
        rows.append(row)
        print(json.dumps(row), file=sys.stderr)
    stages = list(rows[0]["stage_ms"])
    md = [f"`balanced` ({p.directions} directions x {p.steps} steps, {p.bins_per_radius} bins per R, depth only), "
          f"built-in scene, R = {R}; ms, synchronised, median of {a.repeats} after a warm-up. voxel_ao: the whole "
          "frame through the CUDA dispatch; the stages alone, each on the previous one's output (march in float32 "
          "compute, as voxel_ao; float64 for comparison); box_counts: the poster's (128 bins, 7 x 7 x 33).", "",
          "| workload | foreground px | bins | voxel_ao | target | met | sum of stages | " + " | ".join(stages)
          + " | host syncs | first frame s |",
          "|---" * (9 + len(stages)) + "|"]
    for r in rows:
        target, met = ("-", "-") if r["target_ms"] is None else (f"<= {r['target_ms']:.0f}", "yes" if r["met"] else "no")
        md.append(f"| {r['workload']} | {r['foreground']} | {r['bins']} | {r['voxel_ao_ms']:.2f} | "
                  f"{target} | {met} | {r['stages_sum_ms']:.2f} | "
                  + " | ".join(f"{r['stage_ms'][s]:.3f}" for s in stages)
                  + f" | {r['host_syncs']} | {r['first_frame_s']:.1f} |")
    md += ["", "CUDA against the CPU kernels (numba; bitwise the torch oracles), same inputs:", "",
           "| workload | fit, bins, pack, box counts bitwise | march: pixels one ray apart (most rays) | "
           "blur max abs (float32) | frame max abs | frame pixels > 2e-6 | CUDA stages served | CPU frame s |",
           "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        g = r["agreement"]
        same = all(g[k] for k in ("fit_same", "bins_same", "pack_same", "box_counts_same", "march_background_same",
                                  "blur_nan_same"))
        md.append(f"| {r['workload']} | {'yes' if same else 'NO: ' + str(g)} | "
                  f"{100 * g['march_pixels_differing']:.4f} % ({g['march_max_rays']:.0f}) | {g['blur_max_abs']:.2g} | "
                  f"{g['frame_max_abs']:.3g} | {100 * g['frame_pixels_differing']:.3f} % | {', '.join(r['served'])} | "
                  f"{r['cpu_frame_s']:.1f} |")
    md += ["", "Mesh layers and the soft path on the device (no target):", "",
           "| workload | voxelize_mesh ms | its columns differing from the CPU kernel | mesh_voxel_ao ms | "
           "soft forward + backward ms |", "|---|---|---|---|---|"]
    for r in rows:
        md.append(f"| {r['workload']} | {r['voxelize_mesh_ms']:.2f} | {100 * r['voxelize_mesh_columns_differing']:.3f} % "
                  f"| {r['mesh_voxel_ao_ms']:.2f} | {r['soft_forward_backward_ms']:.1f} |")
    bench.write(dict(rows=rows), "\n".join(md))


if __name__ == "__main__":
    main()
