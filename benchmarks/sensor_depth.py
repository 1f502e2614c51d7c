"""Sensor depth (issue 22, item 4): depth-only VSAO on depth degraded as an
RGB-D sensor records it (:func:`vsao_torch.testing.sensor_depth`: Kinect v1 or
RealSense-like axial noise, quantisation, holes at depth edges and random
dropouts), normals estimated from that depth (as ``vsao ao`` has none), against
(i) the same method on the clean depth (normals estimated from it) and (ii) the
1024-spp Embree reference.

    python benchmarks/sensor_depth.py [--width 160 --height 120] [--scenes a,b] [--out benchmarks/results]

Candidates (``balanced``; each a way of reading the noisy depth):

- ``off``: ``sensor_bias=0``, the march as it was.
- ``lift k``: ray origins k sigma nearer the camera (sigma from
  :func:`~vsao_torch.methods.screen.depth_noise`), normals as estimated.
- ``bilateral``: an edge-preserving pre-filter of the depth (5x5 bilateral,
  range 4 sigma) before normals and voxels, then ``off``.
- ``normals``: noisy pixels' normals averaged over 7x7 (depth-weighted), no lift.
- ``normals + lift k``: :func:`~vsao_torch.methods.screen.sensor_inputs`
  with bias k (k = 3: the default, ``sensor_bias=3``).

Reported per noise model and candidate, means over the views: flat-region AO
(pixels the reference sees open, AO > 0.97) on noisy depth and on clean;
SSIM and MAE against the reference over the pixels with depth; mean |AO -
clean AO|; the same over occluded pixels (reference < 0.8: a fix must not
erase contact shadows); and the candidate's change on CLEAN depth (max |dAO|,
0 means bit for bit). Holes: mean AO of the pixels next to a hole against
the same pixels on clean depth (a hole must not darken its neighbours).
References are cached under OUT/cache/sensor_depth. Accuracy only: no timing
is taken but the default's extra cost per map (under whatever load).

--smoke: room_corner at 32x24, view 0, 16-spp reference, the Kinect model only.
"""
import math
import os
import sys
import time

import numpy as np
import torch
import torch.nn.functional as F

from vsao_torch import normals_from_depth, render_gbuffer, voxel_ao
from vsao_torch.bench.harness import Benchmark
from vsao_torch.bench.trade import cached_reference
from vsao_torch.methods.screen import depth_noise
from vsao_torch.metrics import mae, ssim
from vsao_torch.scenes import scene_suite
from vsao_torch.testing import sensor_depth

SCENES = ("open_plane", "room_corner", "box_on_plane", "city_block", "kiva_shelf", "thin_chair", "duck_grazing")
MODELS = ("kinect", "realsense")
#: reference AO above which a pixel is open flat surface, below which occluded
FLAT, OCCLUDED = 0.97, 0.8


def bilateral(depth, sigma, k_range=4.0, half=2):
    """5x5 bilateral of depth, range k_range sigma (identity where sigma is 0)."""
    z = depth.double()
    fg = torch.isfinite(z) & (z > 0)
    zz = torch.where(fg, z, torch.zeros_like(z))
    H, W = z.shape[-2:]
    p, v = F.pad(zz, (half,) * 4), F.pad(fg.double(), (half,) * 4)
    acc, ws = torch.zeros_like(zz), torch.zeros_like(zz)
    s = (k_range * sigma).clamp_min(1e-30)
    for dy in range(2 * half + 1):
        for dx in range(2 * half + 1):
            q = p[..., dy:dy + H, dx:dx + W]
            wt = math.exp(-((dy - half) ** 2 + (dx - half) ** 2) / (2 * (half / 1.5) ** 2)) * \
                v[..., dy:dy + H, dx:dx + W] * torch.exp(-((q - zz) / s) ** 2)
            acc += wt * q
            ws += wt
    return torch.where(fg & (sigma > 0), acc / ws.clamp_min(1e-30), depth.double()).to(depth.dtype)


def lift_only(depth, normals, K, R, k):
    """Origins k sigma nearer, normals as given: the lift without the averaging (via the march's
    own inputs: oriented_ao with sensor_bias=0 on voxels of the depth, origins lifted)."""
    from vsao_torch.checks import per_image
    from vsao_torch.methods import vsao as V
    from vsao_torch.methods.presets import get_preset
    from vsao_torch.methods.screen import edge_aware_blur, finish, prepare
    from vsao_torch.voxel import depth_bins, pack_bins, thickness_bins
    from vsao_torch.voxel.grid import resolve_grid

    cfg = get_preset("balanced")
    normals, K, R = prepare(depth, normals, K, R, "lift_only")
    near, far, per = resolve_grid(depth, R, cfg.bins_per_radius, None, None, cfg.bins)
    B, bins = depth.shape[0], per[0]
    near_t, far_t = per_image(near, B, depth.device, "near"), per_image(far, B, depth.device, "far")
    vox = pack_bins(depth_bins(depth, near_t, far_t, bins), bins,
                    thickness_bins(float(cfg.thickness_at(R)), near_t, far_t, bins, by_image=True))
    origin = depth.double() - k * depth_noise(depth)
    ao = V.march_voxels(vox, near_t, far_t, origin, normals, K, R, cfg.directions, cfg.steps, cfg.traversal)
    return finish(edge_aware_blur(ao, depth, normals, R), depth)


def candidates(depth, K, R):
    """name -> AO (1, 1, H, W) of every candidate on this depth (normals estimated from it)."""
    n = normals_from_depth(depth, K)
    run = lambda **kw: voxel_ao(depth, n, K, radius=R, preset="balanced", **kw)  # noqa: E731
    out = {"off": run(sensor_bias=0)}
    for k in (1, 3):
        out[f"lift {k}"] = lift_only(depth, n, K, R, k)
    fd = bilateral(depth, depth_noise(depth))
    out["bilateral"] = voxel_ao(fd, normals_from_depth(fd, K), K, radius=R, preset="balanced", sensor_bias=0)
    out["normals"] = run(sensor_bias=1e-300)  # the averaging with a lift of ~0
    for k in (1, 2, 3, 4):
        out[f"normals + lift {k}"] = run(sensor_bias=k)
    return out


bench = Benchmark("sensor_depth", __doc__, threads=1, devices=("cpu",))
bench.parser.add_argument("--width", type=int, default=160, help="image width (default: %(default)s)")
bench.parser.add_argument("--height", type=int, default=120, help="image height (default: %(default)s)")
bench.parser.add_argument("--scenes", default=",".join(SCENES),
                          help="suite scenes, comma-separated (default: %(default)s)")
bench.parser.add_argument("--views", default="0,1,2", help="views per scene, comma-separated (default: %(default)s)")
bench.parser.add_argument("--spp", type=int, default=1024, help="reference rays per pixel (default: %(default)s)")
#: --smoke: one scene, one view, tiny.
SMOKE = dict(width=32, height=24, scenes="room_corner", views="0", spp=16)


def main(argv=None):
    a = bench.parse(argv)
    if a.smoke:
        vars(a).update(SMOKE)
    models = MODELS[:1] if a.smoke else MODELS
    cache = os.path.join(a.out, "cache", "sensor_depth")
    os.makedirs(cache, exist_ok=True)
    suite = {n: (m, c, r) for n, m, c, r in scene_suite(a.width, a.height, names=a.scenes.split(","))}
    views = [int(v) for v in a.views.split(",")]
    per_view, clean_change, holes, extra_ms = [], {}, [], []
    for name in a.scenes.split(","):
        mesh, cams, R = suite[name]
        gb = render_gbuffer(mesh, cams)
        for v in views:
            ref, _ = cached_reference(cache, name, v, mesh, cams[v], R, a.spp)
            d, K = gb.depth[v:v + 1], gb.K[v:v + 1]
            clean = candidates(d, K, R)
            for c, ao in clean.items():  # what each candidate does to clean depth
                clean_change[c] = max(clean_change.get(c, 0.0), float((ao - clean["off"]).abs().max()))
            base = clean["off"]
            for model in models:
                nd = sensor_depth(d, model, seed=100 * v + len(name))
                has = nd > 0
                flat, occ = has & (ref > FLAT), has & (ref < OCCLUDED)
                noisy = candidates(nd, K, R)
                for c, ao in noisy.items():
                    per_view.append(dict(scene=name, view=v, model=model, candidate=c,
                                         flat_noisy=float(ao[flat].mean()), flat_clean=float(base[flat].mean()),
                                         flat_ref=float(ref[flat].mean()),
                                         ssim=ssim(ao, ref, has), mae=mae(ao, ref, has),
                                         ssim_clean=ssim(base, ref, has), mae_clean=mae(base, ref, has),
                                         vs_clean=float((ao - base).abs()[has].mean()),
                                         occluded_noisy=float(ao[occ].mean()) if occ.any() else math.nan,
                                         occluded_clean=float(base[occ].mean()) if occ.any() else math.nan,
                                         occluded_ref=float(ref[occ].mean()) if occ.any() else math.nan))
                # holes alone (no noise): the neighbours of a hole against the same pixels on clean depth
                hd = sensor_depth(d, model, seed=100 * v + len(name), noise=False)
                hole = (hd == 0) & (d > 0)
                near_hole = (F.max_pool2d(hole.float(), 3, 1, 1) > 0) & (hd > 0)
                ho = voxel_ao(hd, normals_from_depth(hd, K), K, radius=R, preset="balanced")
                holes.append(dict(scene=name, view=v, model=model, pixels=int(near_hole.sum()),
                                  holes_ao=float(ho[near_hole].mean()), clean_ao=float(base[near_hole].mean()),
                                  ref_ao=float(ref[near_hole].mean())))
                t0 = time.perf_counter()
                voxel_ao(nd, normals_from_depth(nd, K), K, radius=R, preset="balanced")
                t1 = time.perf_counter()
                voxel_ao(nd, normals_from_depth(nd, K), K, radius=R, preset="balanced", sensor_bias=0)
                extra_ms.append(((t1 - t0) - (time.perf_counter() - t1)) * 1e3)
            print(f"{name} view {v} done", file=sys.stderr, flush=True)
    rows = []
    for model in models:
        for c in clean_change:
            sel = [r for r in per_view if r["model"] == model and r["candidate"] == c]
            mean = {k: float(np.nanmean([r[k] for r in sel])) for k in sel[0] if isinstance(sel[0][k], float)}
            rows.append(dict(model=model, candidate=c, views=len(sel), clean_change_max=clean_change[c], **mean))
    meta = dict(width=a.width, height=a.height, scenes=a.scenes.split(","), views=views,
                spp=a.spp, preset="balanced", flat=FLAT, occluded=OCCLUDED,
                extra_ms_median=float(np.median(extra_ms)))
    md = ["# Sensor depth: depth-only `balanced` on RGB-D-like depth\n",
          f"{a.width}x{a.height}, scenes {', '.join(meta['scenes'])}, views {a.views}, {a.spp}-spp Embree reference; "
          f"normals estimated from the (noisy) depth. Flat: reference AO > {FLAT}; occluded: < {OCCLUDED}. "
          f"`clean dAO max`: the candidate's largest change on clean depth (0: bit for bit).\n",
          "| noise | candidate | flat AO noisy | flat AO clean | SSIM | MAE | SSIM clean | MAE clean | "
          "mean abs(AO - clean AO) | occluded AO noisy / clean / reference | clean dAO max |",
          "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        md.append(f"| {r['model']} | {r['candidate']} | {r['flat_noisy']:.4f} | {r['flat_clean']:.4f} | "
                  f"{r['ssim']:.4f} | {r['mae']:.4f} | {r['ssim_clean']:.4f} | {r['mae_clean']:.4f} | "
                  f"{r['vs_clean']:.4f} | {r['occluded_noisy']:.3f} / {r['occluded_clean']:.3f} / {r['occluded_ref']:.3f} | "
                  f"{r['clean_change_max']:.2g} |")
    md += ["", "Holes (no noise; depth 0 at edges and dropouts), mean AO of the pixels next to a hole:", "",
           "| noise model's holes | pixels | AO with holes | AO clean | reference |", "|---|---|---|---|---|"]
    for model in models:
        sel = [h for h in holes if h["model"] == model]
        md.append(f"| {model} | {sum(h['pixels'] for h in sel)} | "
                  f"{np.mean([h['holes_ao'] for h in sel]):.4f} | {np.mean([h['clean_ao'] for h in sel]):.4f} | "
                  f"{np.mean([h['ref_ao'] for h in sel]):.4f} |")
    md += ["", f"Default's extra time per map (noise estimate, normal averaging; median, under load): "
           f"{meta['extra_ms_median']:.1f} ms."]
    bench.write(dict(meta=meta, rows=rows, per_view=per_view, holes=holes), "\n".join(md))


if __name__ == "__main__":
    main()
