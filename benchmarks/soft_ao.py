"""The differentiable VSAO (``voxel_ao(differentiable=...)``) against the hard
one on the demo scene at 160x120, ``balanced``, R = 1, in one process, for
depth-only voxels and for the mesh's layers (voxelized once beforehand, as
``mesh_voxel_ao`` does, so the times compare the marches):

1. how close the soft forward is to the hard output per softness (mean and
   max |soft - hard| over the foreground) and how many foreground pixels get
   a depth gradient (|d sum(AO) / d depth| above 1e-3 of its largest);
2. time: hard forward, soft forward, soft forward + backward,
   straight-through forward + backward, at 1 and 2 threads; medians of
   --repeats after a warm-up.

    python benchmarks/soft_ao.py [--repeats 7] [--out benchmarks/results]

--smoke: 16x12, depth-only voxels, one softness, --threads only.
"""
import torch

import vsao_torch as vs
from vsao_torch.bench.harness import Benchmark
from vsao_torch.checks import foreground
from vsao_torch.methods.presets import get_preset
from vsao_torch.voxel import thickness_bins

SOFTNESS = (0.1, 0.05, 0.02, 0.01, 0.005, 0.001)
THREADS = (1, 2)

bench = Benchmark("soft_ao", __doc__, repeats=7, devices=("cpu",))


def main(argv=None):
    a = bench.parse(argv)
    w, h = (16, 12) if a.smoke else (160, 120)
    softness, threads_ = ((0.02,), (a.threads,)) if a.smoke else (SOFTNESS, THREADS)
    mesh, cam = vs.demo_scene(w, h)
    gb = vs.render_gbuffer(mesh, cam)
    fg = foreground(gb.depth)
    radius = 1.0
    cfg = get_preset("balanced")
    near, far, bins = vs.fit_voxel_range(gb.depth, radius, cfg.bins_per_radius)
    t_bins = thickness_bins(cfg.thickness_per_radius * radius, near, far, bins)
    modes = {"depth only": dict(radius=radius, preset="balanced"),
             "mesh layers": dict(radius=radius, preset="balanced", near=near, far=far,
                                 voxels=vs.kernels.voxelize_mesh(mesh, cam, near, far, bins, solid=True,
                                                                 thickness_bins=t_bins))}
    if a.smoke:
        del modes["mesh layers"]
    closeness, timing = [], []
    for mode, kw in modes.items():
        hard = vs.voxel_ao(gb.depth, gb.normals, gb.K, **kw)
        for s in softness:
            d = gb.depth.clone().requires_grad_(True)
            soft = vs.voxel_ao(d, gb.normals, gb.K, differentiable="soft", softness=s, **kw)
            soft.sum().backward()
            g = d.grad.abs()[fg]
            e = (soft - hard).detach()[fg]
            closeness.append(dict(mode=mode, softness=s, mean_abs=float(e.abs().mean()), max_abs=float(e.abs().max()),
                                  mean=float(e.mean()), with_gradient=float((g > 1e-3 * g.max()).float().mean())))
        for threads in threads_:
            torch.set_num_threads(threads)
            d = gb.depth.clone().requires_grad_(True)
            n = gb.normals.clone().requires_grad_(True)
            runs = {"hard forward": lambda: vs.voxel_ao(gb.depth, gb.normals, gb.K, **kw),
                    "soft forward": lambda: vs.voxel_ao(d, n, gb.K, differentiable="soft", **kw),
                    "soft forward + backward":
                        lambda: vs.voxel_ao(d, n, gb.K, differentiable="soft", **kw).sum().backward(),
                    "straight-through forward + backward":
                        lambda: vs.voxel_ao(d, n, gb.K, differentiable="straight_through", **kw).sum().backward()}
            timing.append(dict(mode=mode, threads=threads, **{k: bench.timing.measure(f)[1] for k, f in runs.items()}))
    torch.set_num_threads(a.threads)
    md = [f"Demo scene {w}x{h}, `balanced` (blurred), R = 1; mesh layers voxelized once beforehand (not timed); "
          f"times: median of {a.repeats} after a warm-up.", "",
          bench.table(["voxels", "softness (R)", "mean abs(soft - hard)", "max abs", "mean soft - hard",
                       "pixels with gradient"],
                      [[c["mode"], str(c["softness"]), f"{c['mean_abs']:.4f}", f"{c['max_abs']:.3f}",
                        f"{c['mean']:+.4f}", f"{c['with_gradient']:.0%}"] for c in closeness])]
    keys = [k for k in timing[0] if k not in ("mode", "threads")]
    md += ["", bench.table(["voxels", "threads"] + [f"{k} (ms)" for k in keys] + ["backward / soft forward"],
                           [[t["mode"], t["threads"]] + [f"{t[k]:.0f}" for k in keys]
                            + [f"{(t['soft forward + backward'] - t['soft forward']) / t['soft forward']:.1f}x"]
                            for t in timing])]
    bench.write(dict(closeness=closeness, timing=timing), "\n".join(md))


if __name__ == "__main__":
    main()
