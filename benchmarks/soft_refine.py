"""Depth refinement through the differentiable VSAO (issue 12): from a noisy
depth map with holes and a target AO image, gradient descent on depth lowers
the AO loss; does it bring depth closer to the truth, and is it the AO
gradient that does it?

Per scene (the demo scene, R = 1, and suite scenes with thin parts and a
grazing view, view 0 each; 160x120, fixed seeds):

1. Sensor: the G-buffer's depth plus Gaussian noise of std
   :data:`NOISE_REL` x depth, rounded to steps of :data:`QUANT_REL` x the
   median depth; holes set to background (0): :data:`BLOBS` discs and a
   silhouette band (every pixel within :data:`BAND` px of a background pixel
   or of an occlusion boundary: a second difference of disparity 1 / z above
   :data:`EDGE_REL` x its value), as an RGB-D sensor drops them.
2. Holes are filled by iterated neighbour mean (each pass sets the hole
   pixels next to known ones to the mean of their known 3x3 neighbours).
   Which pixels are foreground is taken from the target's G-buffer, so the
   silhouette is given, not refined; every foreground pixel is optimised.
3. Targets: the hard ``balanced`` AO of the TRUE depth with normals
   estimated from it (the estimator's own output: the truth minimises the AO
   loss up to the soft-vs-hard gap, "AO loss of the truth"), and the Embree
   reference of the mesh (``vs.reference_ao``, --spp), which the estimator
   does not reproduce exactly at any depth.
4. Adam on depth, in units of each pixel's noise std (lr :data:`LR`), for
   --iters steps; each step's depth gives its normals through the
   differentiable ``vs.normals_from_depth`` (one-sided differences; autograd
   passes through its choice of side) and its AO through
   ``vs.voxel_ao(..., preset="balanced", differentiable="soft",
   softness=SOFTNESS)``, the voxel range fitted once on the filled depth and
   held fixed (the hard target is made with it too). Three objectives, the
   ablation:

   * ``AO``: the AO loss alone, mean (soft AO - target)^2 over the foreground;
   * ``regulariser``: the AO term off: a Huber penalty on depth's second
     differences (in noise stds; planes cost nothing, creases are linear)
     plus the noise model's data term tying observed pixels to their measurement;
   * ``AO + regulariser``: both, the regulariser weighted by :data:`W_REG`.

Reported per iteration: AO loss (also for the regulariser-only run, where it
is only measured) and depth MAE / RMSE over the foreground; at the end also
the hard AO's MAE against the target and the depth MAE over the hole pixels.

    python benchmarks/soft_refine.py [--iters 60] [--spp 512] [--threads 1] [--out benchmarks/results]

Writes soft_refine.json, soft_refine.md and soft_refine.png to OUT.
--smoke: the demo scene only at 24x18, 1 iteration, 16-spp reference.
"""
import math
import statistics
import sys
import time

import torch
import torch.nn.functional as F

import vsao_torch as vs
from vsao_torch.bench.harness import Benchmark, save_figure
from vsao_torch.checks import foreground

#: Depth-proportional noise std (0.4 %: a structured-light sensor at a few
#: metres has about 1 cm at 2.5 m). At the demo's depths (3.5-9.6) this is
#: about half a pixel's footprint, so normals from it are badly noisy.
NOISE_REL = 0.004
#: Depth quantisation step, as a fraction of the median foreground depth.
QUANT_REL = 0.0025
#: Dropped blobs: count and radius range in pixels.
BLOBS, BLOB_RADIUS = 5, (2, 5)
#: Silhouette band: pixels within BAND px of background or of an occlusion
#: boundary (a second difference of disparity above EDGE_REL x its value) are dropped.
BAND, EDGE_REL = 1, 0.05
#: The soft march's logistic width, in units of R (the library default).
SOFTNESS = 0.02
#: Adam's step in noise stds: 30-40 steps reach the AO loss's plateau.
LR = 0.1
#: Regulariser: Huber threshold on a second difference (noise stds) and the
#: weight of the data term. A second difference of pure noise has std
#: sqrt(6) = 2.4 stds; above 2 the penalty grows linearly, so creases and
#: occlusion boundaries are not flattened. W_DATA = 1/2 is the Gaussian
#: noise model's own weight (-log p = (z - obs)^2 / (2 std^2)); filled holes
#: have no data term.
HUBER_DELTA, W_DATA = 2.0, 0.5
#: Weight of the regulariser beside the AO term in ``AO + regulariser``: at
#: the start both terms are of the same order on the demo scene (0.07 and
#: 0.036); 0.03, 0.1 and 1 gave depth MAEs within 1 % of each other at 40
#: steps (demo, W_DATA 0.1).
W_REG = 0.01
#: Suite scenes used besides the demo: thin parts, and a camera 3 degrees above a floor.
SUITE = ("thin_chair", "duck_grazing")
OBJECTIVES = ("AO", "regulariser", "AO + regulariser")


def sensor(depth, seed):
    """Noisy depth with holes (0) of a (1, 1, H, W) float64 depth; see the module docstring."""
    g = torch.Generator().manual_seed(seed)
    fg = foreground(depth)
    z = depth + NOISE_REL * depth * torch.randn(depth.shape, generator=g, dtype=depth.dtype)
    step = QUANT_REL * float(depth[fg].median())
    z = torch.where(fg, torch.round(z / step) * step, torch.zeros_like(z))
    # Silhouette band. Disparity 1 / z is affine in (u, v) on every plane, so
    # its second difference is ~0 on surfaces at any slope (a grazing floor
    # too) and large across an occlusion boundary. Tested on the interior:
    # the image's own border is not a silhouette.
    disp = torch.where(fg, 1 / depth, torch.zeros_like(depth))
    H, W = depth.shape[-2:]
    edge = ~fg
    for dim in (2, 3):
        a, b, c = (disp.narrow(dim, k, disp.shape[dim] - 2) for k in range(3))
        edge.narrow(dim, 1, disp.shape[dim] - 2).logical_or_((a + c - 2 * b).abs() > EDGE_REL * b)
    drop = F.max_pool2d(edge.double(), 2 * BAND + 1, 1, BAND) > 0
    # Blobs centred on random foreground pixels.
    ii, jj = torch.meshgrid(torch.arange(H), torch.arange(W), indexing="ij")
    where = fg[0, 0].nonzero()
    for _ in range(BLOBS):
        ci, cj = where[int(torch.randint(len(where), (1,), generator=g))].tolist()
        r = float(torch.randint(BLOB_RADIUS[0], BLOB_RADIUS[1] + 1, (1,), generator=g))
        drop[0, 0] |= (ii - ci) ** 2 + (jj - cj) ** 2 <= r * r
    return torch.where(drop, torch.zeros_like(z), z)


def fill_holes(z, fg):
    """Iterated neighbour mean: each pass gives every foreground hole pixel
    with a known 3x3 neighbour the mean of its known neighbours. A hole cut
    off from every known pixel (a thin part wholly dropped, at low
    resolution) gets the median known depth."""
    known = foreground(z) & fg
    z = torch.where(known, z, torch.zeros_like(z))
    ones = torch.ones(1, 1, 3, 3, dtype=z.dtype)
    while (fg & ~known).any():
        s = F.conv2d(z, ones, padding=1)
        c = F.conv2d(known.to(z.dtype), ones, padding=1)
        new = fg & ~known & (c > 0)
        if not new.any():
            return torch.where(fg & ~known, z[known].median(), z)
        z = torch.where(new, s / c.clamp_min(1), z)
        known = known | new
    return z


def second_difference_penalty(z, scale, fg):
    """Huber of depth's second differences along rows and columns (in units
    of ``scale``), over triplets all in ``fg``, per foreground pixel."""
    total = 0
    for dim in (2, 3):
        n = z.shape[dim]
        a, b, c = (z.narrow(dim, k, n - 2) for k in range(3))
        ok = fg.narrow(dim, 0, n - 2) & fg.narrow(dim, 1, n - 2) & fg.narrow(dim, 2, n - 2)
        r = ((a + c - 2 * b) / scale.narrow(dim, 1, n - 2))[ok]
        total = total + F.huber_loss(r, torch.zeros_like(r), delta=HUBER_DELTA, reduction="sum")
    return total / fg.sum()


def refine(objective, obs, z0, truth, fg, holes, K, targets, fit, ao_kw, iters):
    """Adam on depth from ``z0`` for one of :data:`OBJECTIVES`, its AO term
    against ``targets[fit]`` (unused by ``regulariser``). The AO loss
    against every target is recorded.

    Returns:
        (curve, end): per iteration ``ao_loss`` (a list per target name),
        ``depth_mae`` and ``depth_rmse`` (iterations 0..iters) and ``seconds``
        per step; at the end ``hard_ao_mae`` per target and ``hole_depth_mae``.
    """
    # Each pixel's noise std; 1 on background so that no 0 / 0 reaches a gradient.
    sigma = NOISE_REL * torch.where(fg, z0, torch.ones_like(z0))
    observed = fg & ~holes
    offset = torch.zeros_like(z0, requires_grad=True)  # depth = z0 + offset * sigma
    opt = torch.optim.Adam([offset], lr=LR)
    use_ao = objective != "regulariser"
    curve = dict(ao_loss={t: [] for t in targets}, depth_mae=[], depth_rmse=[], seconds=[])
    for it in range(iters + 1):
        t = time.perf_counter()
        z = torch.where(fg, z0 + offset * sigma, torch.zeros_like(z0))
        with torch.set_grad_enabled(use_ao and it < iters):
            ao = vs.voxel_ao(z, vs.normals_from_depth(z, K), K, differentiable="soft", **ao_kw)
        losses = {name: ((ao - target)[fg] ** 2).mean() for name, target in targets.items()}
        err = (z - truth)[fg].detach()
        for name, loss_ao in losses.items():
            curve["ao_loss"][name].append(float(loss_ao.detach()))
        curve["depth_mae"].append(float(err.abs().mean()))
        curve["depth_rmse"].append(float(err.pow(2).mean().sqrt()))
        if it == iters:
            break
        loss = losses[fit] if use_ao else 0
        if objective != "AO":
            reg = second_difference_penalty(z, sigma, fg) + W_DATA * (((z - obs) / sigma)[observed] ** 2).mean()
            loss = loss + (W_REG if use_ao else 1.0) * reg
        opt.zero_grad()
        loss.backward()
        opt.step()
        curve["seconds"].append(time.perf_counter() - t)
    z = z.detach()
    hard = vs.voxel_ao(z, vs.normals_from_depth(z, K), K, **{k: v for k, v in ao_kw.items() if k != "softness"})
    end = dict(hard_ao_mae={name: float((hard - target)[fg].abs().mean()) for name, target in targets.items()},
               hole_depth_mae=float((z - truth)[holes].abs().mean()))
    return curve, end


def scenes(width, height, suite=SUITE):
    """(name, mesh, camera, R): the demo scene and view 0 of the ``suite`` scenes (default the hard cases)."""
    mesh, cam = vs.demo_scene(width, height)
    out = [("demo", mesh, cam, 1.0)]
    if not suite:
        return out
    out += [(name, mesh, cams[0], radius) for name, mesh, cams, radius
            in vs.scene_suite(width, height, names=suite)]
    return out


def plot(path, results):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(len(results), 2, figsize=(9, 2.3 * len(results)), squeeze=False)
    for r, res in enumerate(results):
        for c, key in enumerate(("ao_loss", "depth_mae")):
            ax = axes[r, c]
            for obj, curve in res["runs"].items():
                ax.plot(curve[key], label=obj)
            if key == "ao_loss":
                ax.axhline(res["truth_ao_loss"], color="k", ls=":", lw=1, label="truth")
                ax.set_yscale("log")
            ax.set_title(f"{res['scene']}, target {res['target']}: "
                         + ("AO loss (MSE)" if key == "ao_loss" else "depth MAE (scene units)"), fontsize=8)
            ax.tick_params(labelsize=7)
            if r == len(results) - 1:
                ax.set_xlabel("iteration", fontsize=8)
    axes[0, 0].legend(fontsize=7)
    fig.tight_layout()
    save_figure(fig, path, dpi=80)


# --threads 1: on a shared 2-core machine 2 threads ran 5x slower per step
bench = Benchmark("soft_refine", __doc__, threads=1, devices=("cpu",))
bench.parser.add_argument("--iters", type=int, default=60, help="Adam steps per objective (default: %(default)s)")
bench.parser.add_argument("--spp", type=int, default=512, help="Embree reference rays per pixel (default: %(default)s)")
bench.parser.add_argument("--width", type=int, default=160, help="image width (default: %(default)s)")
bench.parser.add_argument("--height", type=int, default=120, help="image height (default: %(default)s)")
#: --smoke: the demo scene only, tiny, one step.
SMOKE = dict(iters=1, spp=16, width=24, height=18)


def main(argv=None):
    a = bench.parse(argv)
    if a.smoke:
        vars(a).update(SMOKE)
    results = []
    for seed, (name, mesh, cam, radius) in enumerate(scenes(a.width, a.height, () if a.smoke else SUITE)):
        gb = vs.render_gbuffer(mesh, cam)
        truth, K = gb.depth.double(), gb.K.double()
        fg = foreground(truth)  # the target's G-buffer decides what is foreground
        obs = sensor(truth, seed)
        holes = fg & ~foreground(obs)
        z0 = fill_holes(obs, fg)
        near, far, bins = vs.fit_voxel_range(z0, radius, vs.PRESETS["balanced"].bins_per_radius)
        ao_kw = dict(radius=radius, preset="balanced", near=near, far=far, bins=bins, softness=SOFTNESS)
        hard_kw = {k: v for k, v in ao_kw.items() if k != "softness"}
        targets = {"hard balanced": vs.voxel_ao(truth, vs.normals_from_depth(truth, K), K, **hard_kw),
                   "Embree": vs.reference_ao(mesh, cam, radius, spp=a.spp, seed=seed).ao.double()}
        with torch.no_grad():
            truth_ao = vs.voxel_ao(truth, vs.normals_from_depth(truth, K), K, differentiable="soft", **ao_kw)
        # The regulariser ignores the target: one run, its AO loss measured against both.
        runs = {(obj, fit): refine(obj, obs, z0, truth, fg, holes, K, targets, fit, ao_kw, a.iters)
                for obj in OBJECTIVES for fit in (targets if obj != "regulariser" else [None])}
        for tname, target in targets.items():
            res = dict(scene=name, target=tname, radius=radius, size=[a.width, a.height],
                       holes=float(holes.sum() / fg.sum()),
                       hole_depth_mae_start=float((z0 - truth)[holes].abs().mean()),
                       truth_ao_loss=float(((truth_ao - target)[fg] ** 2).mean()), runs={}, end={})
            for obj in OBJECTIVES:
                curve, end = runs[obj, None if obj == "regulariser" else tname]
                res["runs"][obj] = dict(curve, ao_loss=curve["ao_loss"][tname])
                res["end"][obj] = dict(end, hard_ao_mae=end["hard_ao_mae"][tname])
                c = res["runs"][obj]
                print(f"{name:12s} {tname:13s} {obj:17s} AO loss {c['ao_loss'][0]:.5f} -> {c['ao_loss'][-1]:.5f}  "
                      f"depth MAE {c['depth_mae'][0]:.5f} -> {c['depth_mae'][-1]:.5f}  "
                      f"({sum(c['seconds']):.0f} s)", file=sys.stderr, flush=True)
            results.append(res)
    meta = dict(noise_rel=NOISE_REL, quant_rel=QUANT_REL, blobs=BLOBS, blob_radius=BLOB_RADIUS, band=BAND,
                edge_rel=EDGE_REL, softness=SOFTNESS, lr=LR, huber_delta=HUBER_DELTA, w_data=W_DATA, w_reg=W_REG,
                iters=a.iters, spp=a.spp)
    md = [f"{a.width}x{a.height}, `balanced`, softness {SOFTNESS} R, Adam lr {LR} noise stds, "
          f"{a.iters} iterations; noise {NOISE_REL:.1%} of depth, quantised to {QUANT_REL:.2%} of the median depth, "
          f"holes filled by neighbour mean; foreground from the target's G-buffer. Depth errors in scene units "
          f"over the foreground (holes: over the filled hole pixels). AO loss: mean (soft AO - target)^2.", "",
          "| scene (R) | target | objective | AO loss start | end | truth | depth MAE start | end | RMSE start | end "
          "| hole MAE start | end | hard AO MAE end | s / step |", "|---" * 14 + "|"]
    for res in results:
        for obj, c in res["runs"].items():
            e = res["end"][obj]
            md.append(f"| {res['scene']} ({res['radius']}) | {res['target']} | {obj} | {c['ao_loss'][0]:.5f} | "
                      f"{c['ao_loss'][-1]:.5f} | {res['truth_ao_loss']:.5f} | {c['depth_mae'][0]:.4f} | "
                      f"{c['depth_mae'][-1]:.4f} | {c['depth_rmse'][0]:.4f} | {c['depth_rmse'][-1]:.4f} | "
                      f"{res['hole_depth_mae_start']:.4f} | {e['hole_depth_mae']:.4f} | {e['hard_ao_mae']:.4f} | "
                      f"{statistics.median(c['seconds'] or [math.nan]):.2f} |")
    bench.write(dict(settings=meta, results=results), "\n".join(md))
    plot(bench.path("soft_refine.png"), results)


if __name__ == "__main__":
    main()
