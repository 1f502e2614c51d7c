"""Gross errors of mesh-layer VSAO (issue 21, "black specks at silhouettes"):
foreground pixels whose AO is off by more than 0.5 from a 1024-spp Embree
reference, on isolated pybullet_data meshes seen from outside (sphere views,
as ``vsao bake`` places them) and on the held-out views of the scene suite.

    python benchmarks/mesh_specks.py [--spp 1024] [--width 160 --height 120] [--out benchmarks/results]

Foreground: pixels the G-buffer and the reference's primary rays both hit
(where only one of them hits, the reference has no AO to compare with; those
pixels are counted apart as ``one_sided``). Also counts the pixels whose
rendered normal faces away from the camera (the silhouettes' shading normals).
References are cached under OUT/cache/mesh_specks (delete to recompute).
Writes mesh_specks.json and mesh_specks.md to OUT.

--smoke: the duck from one view and one suite scene (box_on_plane), 32x24, a 16-spp reference.
"""
import json
import os
import sys
import time

import numpy as np
import torch

from vsao_torch import as_mesh, mesh_voxel_ao, reference_ao, render_gbuffer, voxel_ao
from vsao_torch.bench.harness import Benchmark
from vsao_torch.dataset.views import view_cameras
from vsao_torch.embree import EmbreeScene
from vsao_torch.io import atomic_path
from vsao_torch.scenes import pybullet_data_path, scene_suite

#: Isolated meshes seen from outside: a scan that is not watertight (duck),
#: closed ones (bunny, teddy) and a dense sphere of panels (soccer ball).
MESHES = ("duck.obj", "bunny.obj", "teddy2_VHACD_CHs.obj", "soccerball.obj")
HELD_OUT = 2
GROSS = 0.5

bench = Benchmark("mesh_specks", __doc__, devices=("cpu",))
ap = bench.parser
ap.add_argument("--spp", type=int, default=1024, help="reference rays per pixel (default: %(default)s)")
ap.add_argument("--width", type=int, default=160, help="image width (default: %(default)s)")
ap.add_argument("--height", type=int, default=120, help="image height (default: %(default)s)")
ap.add_argument("--views", type=int, default=4, help="sphere views per isolated mesh (default: %(default)s)")
ap.add_argument("--radius", type=float, default=0.1, help="AO radius of the isolated meshes, a fraction of the "
                "bounding-box diagonal (as `vsao bake --radius 0.1x`; default: %(default)s)")
ap.add_argument("--meshes", nargs="*", default=list(MESHES), help="isolated pybullet_data meshes (default: %(default)s)")
ap.add_argument("--scenes", nargs="*", default=None, help="suite scenes (default: all), held-out view only")
ap.add_argument("--backend", default=None, help="G-buffer backend (render_gbuffer's; default auto)")
ap.add_argument("--tag", default="", help="suffix of the output files' names (default: none)")


def reference(cache, key, mesh, cams, radius, spp, seed):
    """(ao, depth) of the reference, (B, 1, H, W), cached as .npz under ``cache``."""
    path = os.path.join(cache, f"{key}_spp{spp}.npz")
    if os.path.exists(path):
        z = np.load(path)
        return torch.from_numpy(z["ao"]), torch.from_numpy(z["depth"])
    r = reference_ao(mesh, cams, radius, spp=spp, seed=seed)
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as f:
            np.savez(f, ao=r.ao.numpy(), depth=r.depth.numpy())
    return r.ao, r.depth


def facing_away(gb):
    """(B, 1, H, W) bool: foreground pixels whose normal faces away from the camera."""
    B, _, H, W = gb.depth.shape
    K = gb.K.double()
    j = torch.arange(W, dtype=torch.float64).view(1, 1, W) + 0.5
    i = torch.arange(H, dtype=torch.float64).view(1, H, 1) + 0.5
    x = (j - K[:, 0, 2].view(B, 1, 1)) / K[:, 0, 0].view(B, 1, 1)
    y = -(i - K[:, 1, 2].view(B, 1, 1)) / K[:, 1, 1].view(B, 1, 1)
    ray = torch.stack([x.expand(B, H, W), y.expand(B, H, W), -torch.ones(B, H, W, dtype=torch.float64)], 1)
    return ((gb.normals.double() * ray).sum(1, keepdim=True) > 0) & (gb.depth > 0)


def count(name, gb, ao, ref_ao, ref_depth, methods):
    fg = (gb.depth > 0) & (ref_depth > 0)
    row = {"case": name, "foreground": int(fg.sum()), "one_sided": int(((gb.depth > 0) != (ref_depth > 0)).sum()),
           "facing_away_normals": int(facing_away(gb).sum())}
    for m in methods:
        err = (ao[m] - ref_ao).abs()
        bad = fg & (err > GROSS)
        row[m] = {"gross": int(bad.sum()), "too_dark": int((bad & (ao[m] < ref_ao)).sum()),
                  "max_err": float(err[fg].max()) if fg.any() else 0.0,
                  "mae": float(err[fg].mean()) if fg.any() else 0.0,
                  "worst": [list(map(int, p)) for p in bad.nonzero()[:8].tolist()]}
    return row


def run_methods(mesh, cams, gb, radius):
    return {"mesh balanced": mesh_voxel_ao(mesh, cams, gb.depth, gb.normals, gb.K, radius, "balanced"),
            "depth balanced": voxel_ao(gb.depth, gb.normals, gb.K, radius=radius, preset="balanced")}


def main(argv=None):
    a = bench.parse(argv)
    if a.smoke:
        a.width, a.height, a.spp, a.views, a.meshes, a.scenes = 32, 24, 16, 1, ["duck.obj"], ["box_on_plane"]
    cache = os.path.join(a.out, "cache", "mesh_specks")
    os.makedirs(cache, exist_ok=True)
    W, H = a.width, a.height
    methods = ("mesh balanced", "depth balanced")
    rows = []
    t0 = time.time()
    for name in a.meshes:
        mesh = as_mesh(pybullet_data_path(name))
        radius = a.radius * float(np.linalg.norm(mesh.extents))
        cams = view_cameras(mesh.bounds, a.views, W, H)
        scene = EmbreeScene.of(mesh)
        gb = render_gbuffer(mesh, cams, backend=a.backend)
        ref_ao, ref_d = reference(cache, f"{name}_{a.views}v_{W}x{H}_R{a.radius}x", scene, cams, radius, a.spp, 0)
        rows.append({**count(name, gb, run_methods(scene, cams, gb, radius), ref_ao, ref_d, methods),
                     "kind": "isolated", "radius": radius})
        print(json.dumps({k: rows[-1][k] for k in ("case", "foreground", "facing_away_normals")}),
              {m: rows[-1][m]["gross"] for m in methods}, f"{time.time() - t0:.0f}s", file=sys.stderr)
    for name, mesh, cams, radius in scene_suite(W, H, names=a.scenes):
        cam = cams[HELD_OUT]
        scene = EmbreeScene.of(mesh)
        gb = render_gbuffer(mesh, [cam], backend=a.backend)
        ref_ao, ref_d = reference(cache, f"{name}_v{HELD_OUT}_{W}x{H}_R{radius}", scene, [cam], radius, a.spp,
                                  1000 + HELD_OUT)
        rows.append({**count(name, gb, run_methods(scene, [cam], gb, radius), ref_ao, ref_d, methods),
                     "kind": "scene", "radius": radius})
        print(json.dumps({k: rows[-1][k] for k in ("case", "foreground", "facing_away_normals")}),
              {m: rows[-1][m]["gross"] for m in methods}, f"{time.time() - t0:.0f}s", file=sys.stderr)
    summary = {}
    for kind in ("isolated", "scene"):
        part = [r for r in rows if r["kind"] == kind]
        fg = sum(r["foreground"] for r in part)
        summary[kind] = {"foreground": fg, **{m: {"gross": sum(r[m]["gross"] for r in part),
                                                  "too_dark": sum(r[m]["too_dark"] for r in part),
                                                  "fraction": sum(r[m]["gross"] for r in part) / max(fg, 1),
                                                  "max_err": max((r[m]["max_err"] for r in part), default=0.0)}
                                              for m in methods}}
    result = {"spp": a.spp, "size": [W, H], "views": a.views, "radius_fraction": a.radius, "gross_threshold": GROSS,
              "backend": a.backend or "auto", "summary": summary, "rows": rows}
    table = [[r["case"], r["foreground"], r["facing_away_normals"],
              *(f"{r[m]['gross']} ({r[m]['too_dark']}) / {r[m]['max_err']:.2f}" for m in methods)] for r in rows]
    table += [[f"**{kind}**", s["foreground"], "",
               *(f"{s[m]['gross']} ({s[m]['too_dark']}), {s[m]['fraction']:.2e} / {s[m]['max_err']:.2f}" for m in methods)]
              for kind, s in summary.items()]
    lines = [f"# Gross errors (|AO - reference| > {GROSS}), {W}x{H}, {a.spp}-spp reference", "",
             bench.table(["case", "foreground", "facing-away normals",
                          *(f"{m}: gross (too dark) / max err" for m in methods)], table)]
    bench.write(result, "\n".join(lines), stem=f"mesh_specks{a.tag}")


if __name__ == "__main__":
    main()
