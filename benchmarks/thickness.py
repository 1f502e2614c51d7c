"""Depth-only thickness candidates, chosen by cross-validation over scenes.

Every view of every scene of the suite, depth-only VSAO with `balanced`'s rays, one candidate
thickness model per row: the constant slab of 0.1 (0.5 R) and others, and the screen-extent model
(vsao_torch.voxel.thickness) at several c (thickness per unit of extent) and caps. Scored against
1024-spp Embree references (cached; shared with `vsao bench` when --cache is its cache). The
candidate is chosen on the training folds by mean SSIM and scored on the held-out fold's scenes:
no view of a test scene is seen by the choice.

    python benchmarks/thickness.py [--size 320x240] [--cache benchmarks/results/trade/cache]

Writes benchmarks/results/thickness.{json,md}. Accuracy only: nothing here is timed.
--smoke: two scenes at 32x24, view 0, 16-spp references cached under --out, two candidates.
"""
import dataclasses
import os
import sys

import numpy as np
from tqdm import tqdm

from vsao_torch import render_gbuffer, score
from vsao_torch.bench import DEFAULT_FOLDS, cached_reference, cross_validate, fixed, scene_folds
from vsao_torch.bench.folds import best_by
from vsao_torch.bench.harness import Benchmark
from vsao_torch.embree import EmbreeScene
from vsao_torch.methods.presets import PRESETS
from vsao_torch.methods.vsao import oriented_ao
from vsao_torch.scenes import SCENE_KINDS, scene_suite

RESULTS = os.path.join(os.path.dirname(os.path.abspath(__file__)), "results")
#: (label, thickness_per_extent, cap in R): c None = the constant slab of that many R.
CANDIDATES = [("slab 0.5 R", None, 0.5), ("slab 1 R", None, 1.0)] + [
    (f"extent c={c:g}, cap {cap:g} R", c, cap) for c in (0.75, 1.0, 1.5, 2.0) for cap in (1.0, 2.0)]
#: --smoke: the smallest case that still cross-validates (two scenes, so two folds).
SMOKE = dict(size="32x24", spp=16, scenes=["box_on_plane", "room_corner"], views=[0])
SMOKE_CANDIDATES = [CANDIDATES[0], CANDIDATES[2]]

bench = Benchmark("thickness", __doc__, devices=("cpu",))
bench.parser.add_argument("--size", default="320x240", help="WIDTHxHEIGHT of every view (default: %(default)s)")
bench.parser.add_argument("--cache", default=None,
                          help="reference cache (default: benchmarks/results/trade/cache, shared with vsao bench; "
                               "with --smoke OUT/cache)")
bench.parser.add_argument("--spp", type=int, default=1024, help="reference rays per pixel (default: %(default)s)")
bench.parser.add_argument("--scenes", nargs="*", default=None, help="suite scenes (default: all)")
bench.parser.add_argument("--views", nargs="+", type=int, default=[0, 1, 2], help="views per scene (default: 0 1 2)")
bench.parser.add_argument("--folds", type=int, default=DEFAULT_FOLDS,
                          help="folds of the hold-out by scene (default: %(default)s; at most the scenes)")


def main(argv=None):
    a = bench.parse(argv)
    if a.smoke:
        vars(a).update(SMOKE)
    candidates = SMOKE_CANDIDATES if a.smoke else CANDIDATES
    W, H = (int(v) for v in a.size.split("x"))
    cache = a.cache or (os.path.join(a.out, "cache") if a.smoke else os.path.join(RESULTS, "trade", "cache"))
    os.makedirs(cache, exist_ok=True)
    suite = scene_suite(W, H, names=a.scenes or None)
    rows = []
    bar = tqdm(total=len(suite) * len(a.views), desc="views", file=sys.stderr)
    for name, mesh, cams, radius in suite:
        escene = EmbreeScene(mesh)
        for v in a.views:
            cam = cams[v]
            gb = render_gbuffer(mesh, cam)
            ref, _ = cached_reference(cache, name, v, escene, cam, radius, a.spp)
            fg = gb.depth > 0
            for label, c, cap in candidates:
                # the slab: thickness_per_radius; the extent model: capped at `thickness` (scene units)
                cfg = dataclasses.replace(PRESETS["balanced"], thickness_per_extent=c, thickness_per_radius=cap) \
                    if c is None else dataclasses.replace(PRESETS["balanced"], thickness_per_extent=c,
                                                         thickness=cap * radius)
                ao = oriented_ao(gb.depth, gb.normals, gb.K, radius=radius, config=cfg)
                rows.append(dict(scene=name, kind=SCENE_KINDS.get(name, "?"), view=v, setting=label,
                                 **score(ao, ref, fg)))
            bar.update(1)
    bar.close()
    folds = scene_folds([s[0] for s in suite], min(a.folds, len(suite)))
    key = lambda r: r["setting"]  # noqa: E731
    cv = {label: cross_validate(rows, fixed(label), folds, key=key) for label, _, _ in candidates}
    chosen = cross_validate(rows, best_by(key, "ssim"), folds, key=key)
    md = [f"Depth-only thickness candidates, {W}x{H}, views {', '.join(map(str, a.views))} of {len(suite)} scenes, "
          f"{a.spp}-spp Embree references, `balanced` rays. Held out by scene: {len(folds)} folds "
          "(vsao_torch.bench.scene_folds).", "",
          "| candidate | SSIM | MAE | > 0.5 off | held-out SSIM (mean / worst fold) | held-out MAE (mean / worst) |",
          "|---|---|---|---|---|---|"]
    for label, _, _ in candidates:
        r = [x for x in rows if x["setting"] == label]
        m, w = cv[label]["mean"], cv[label]["worst"]
        md.append(f"| {label} | {np.mean([x['ssim'] for x in r]):.4f} | {np.mean([x['mae'] for x in r]):.4f} | "
                  f"{100 * np.mean([x['gross'] for x in r]):.3f} % | {m['ssim']:.4f} / {w['ssim']:.4f} | "
                  f"{m['mae']:.4f} / {w['mae']:.4f} |")
    md += ["", "Chosen on the training folds by mean SSIM, scored on the held-out fold:", "",
           "| fold | chosen | SSIM | MAE | > 0.5 off |", "|---|---|---|---|---|"]
    md += [f"| {f['fold']} | {f['setting']} | {f['ssim']:.4f} | {f['mae']:.4f} | {100 * f['gross']:.3f} % |"
           for f in chosen["folds"]]
    md += [f"| mean / worst | | {chosen['mean']['ssim']:.4f} / {chosen['worst']['ssim']:.4f} | "
           f"{chosen['mean']['mae']:.4f} / {chosen['worst']['mae']:.4f} | "
           f"{100 * chosen['mean']['gross']:.3f} / {100 * chosen['worst']['gross']:.3f} % |", "",
           "Per scene kind (SSIM / MAE):", "", "| kind | " + " | ".join(l for l, _, _ in candidates) + " |",
           "|---" * (len(candidates) + 1) + "|"]
    for kind in sorted({r["kind"] for r in rows}):
        cells = []
        for label, _, _ in candidates:
            r = [x for x in rows if x["kind"] == kind and x["setting"] == label]
            cells.append(f"{np.mean([x['ssim'] for x in r]):.3f} / {np.mean([x['mae'] for x in r]):.4f}")
        md.append(f"| {kind} | " + " | ".join(cells) + " |")
    bench.write(dict(size=[W, H], spp=a.spp, folds=folds, rows=rows, cv=cv, chosen=chosen), "\n".join(md))


if __name__ == "__main__":
    main()
