"""Views per second of the dataset commands, end to end, as a user runs them:
each row is one real ``vsao bake`` (or ``vsao ao``) process on a fresh output
folder, its wall time measured from outside (start-up included), and the
time per stage from the run's own ``--summary``.

    python benchmarks/dataset_speed.py [--size 512] [--views 16] [--out benchmarks/results]

Meshes: four from pybullet_data (Z-up), ``--views`` each, radius 0.05x of
each mesh's diagonal, the default --workers (0 on 2 cores) unless a row
says. Stages: start-up = wall - the run's own loop time (the first batch's
kernel load and GL set-up fall inside the loop); load and render run in the
render workers (beside the AO) when workers >= 1;
AO and write in the main process. The voxelization share of a mesh-layer AO
is measured apart, in this process, on the same views.

--smoke: one mesh, one view at 32x32: one bake (balanced, mesh layers), one
``vsao ao`` (fast), no ray engine.
"""
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time

import numpy as np

from vsao_torch.bench.harness import Benchmark
from vsao_torch.scenes import pybullet_data_path

MESHES = ["duck.obj", "teddy2_VHACD_CHs.obj", "bunny.obj", "stone.obj"]

bench = Benchmark("dataset_speed", __doc__, devices=("cpu",))
bench.parser.add_argument("--size", type=int, default=512, help="image width and height (default: %(default)s)")
bench.parser.add_argument("--views", type=int, default=16, help="views per mesh (default: %(default)s)")
bench.parser.add_argument("--no-ray", action="store_true", help="leave out the ray engine's row")


def run(cmd, summary):
    t0 = time.perf_counter()
    p = subprocess.run(cmd, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if p.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)} failed ({p.returncode}):\n{p.stderr[-2000:]}")
    s = json.load(open(summary))
    return wall, s


def bake_row(label, meshes, work, size, views, extra, engine="local", threads=None):
    out = os.path.join(work, label.replace(" ", "_").replace(",", ""))
    shutil.rmtree(out, ignore_errors=True)
    summary = out + ".json"
    cmd = [sys.executable, "-m", "vsao_torch", "bake", *meshes, "--out", out, "--views", str(views), "--width",
           str(size), "--height", str(size), "--radius", "0.05x", "--up", "z", "--quiet", "--summary", summary,
           "--engine", engine, *extra]
    wall, s = run(cmd, summary)
    n = s["ok"] + s["failed"]
    st = s["stages_s"]
    row = dict(command="bake", label=label, engine=engine, views=n, failed=s["failed"], wall_s=wall,
               views_per_s=n / wall, loop_views_per_s=s["views_per_s"], startup_s=wall - s["seconds"],
               **{f"{k}_s": v for k, v in st.items()})
    print(f"bake {label:<34} {n} views  {wall:6.1f} s  {n / wall:5.2f} views/s end to end  "
          f"(start-up {row['startup_s']:.1f} s; " + ", ".join(f"{k} {v:.1f} s" for k, v in st.items()) + ")",
          flush=True)
    return row, out


def ao_row(label, depth_dir, work, intrinsics, extra):
    out = os.path.join(work, "ao_" + label.replace(" ", "_"))
    shutil.rmtree(out, ignore_errors=True)
    summary = out + ".json"
    cmd = [sys.executable, "-m", "vsao_torch", "ao", depth_dir, "--out", out, "--intrinsics", intrinsics,
           "--convention", "opengl", "--radius", "0.05", "--quiet", "--summary", summary, *extra]
    wall, s = run(cmd, summary)
    n = s["ok"] + s["failed"]
    row = dict(command="ao", label=label, engine="local", views=n, failed=s["failed"], wall_s=wall,
               views_per_s=n / wall, loop_views_per_s=s["views_per_s"], startup_s=wall - s["seconds"],
               **{f"{k}_s": v for k, v in s["stages_s"].items()})
    print(f"ao   {label:<34} {n} maps   {wall:6.1f} s  {n / wall:5.2f} views/s end to end  "
          f"(start-up {row['startup_s']:.1f} s)", flush=True)
    return row


def voxelization_share(bake_out, preset, measure):
    """Of one mesh's mesh-layer AO, the part spent voxelizing the mesh (same views, this process)."""
    import torch
    import trimesh

    from vsao_torch import kernels, mesh_voxel_ao
    from vsao_torch.camera import load_camera
    from vsao_torch.methods.presets import get_preset
    from vsao_torch.voxel import fit_voxel_range, thickness_bins

    recs = [json.loads(line) for line in open(os.path.join(bake_out, "manifest.jsonl"))]
    recs = [r for r in recs if r["mesh"].endswith(MESHES[0])]
    cams = [load_camera(os.path.join(bake_out, r["files"]["camera"])) for r in recs]
    depth = torch.stack([torch.from_numpy(np.load(os.path.join(bake_out, r["files"]["depth"][0])))[None] for r in recs])
    normals = torch.stack([torch.from_numpy(np.load(os.path.join(bake_out, r["files"]["normals"][0]))).permute(2, 0, 1)
                           for r in recs])
    K = torch.stack([c.K for c in cams])
    mesh = trimesh.load(recs[0]["mesh"], force="mesh")
    R = recs[0]["radius"]
    cfg = get_preset(preset)
    near, far, bins = fit_voxel_range(depth, R, cfg.bins_per_radius)
    t = thickness_bins(cfg.thickness_per_radius * R, near, far, bins)
    vox_ms = measure(lambda: kernels.voxelize_mesh(mesh, cams, near, far, bins, solid=True, thickness_bins=t))[1]
    all_ms = measure(lambda: mesh_voxel_ao(mesh, cams, depth, normals, K, R, preset))[1]
    return vox_ms, all_ms


def main(argv=None):
    a = bench.parse(argv)
    names = MESHES[:1] if a.smoke else MESHES
    if a.smoke:
        a.size, a.views, a.no_ray = 32, 1, True
    meshes = [pybullet_data_path(m) for m in names]
    os.makedirs(a.out, exist_ok=True)
    work = tempfile.mkdtemp(prefix="vsao-dataset-speed-", dir=a.out if a.smoke else None)  # smoke: all under --out
    rows = []
    configs = [("vsao fast, mesh layers", ["--preset", "fast"]),
               ("vsao balanced, mesh layers", ["--preset", "balanced"]),
               ("vsao accurate, mesh layers", ["--preset", "accurate"]),
               ("vsao balanced, depth only", ["--preset", "balanced", "--layers", "depth"]),
               ("reference 64 spp", ["--method", "reference", "--spp", "64"]),
               ("vsao balanced, workers 1", ["--preset", "balanced", "--workers", "1"]),
               ("vsao balanced, workers 2", ["--preset", "balanced", "--workers", "2"])]
    if a.smoke:
        configs = [c for c in configs if c[0] == "vsao balanced, mesh layers"]
    outs = {}
    for label, extra in configs:
        row, outs[label] = bake_row(label, meshes, work, a.size, a.views, extra)
        rows.append(row)
    if not a.no_ray:
        try:
            import ray  # noqa: F401

            row, _ = bake_row("vsao balanced, ray engine", meshes, work, a.size, a.views, ["--preset", "balanced"],
                              engine="ray")
            rows.append(row)
        except ImportError:
            print("ray is not installed: the ray engine row is left out")
    # `vsao ao` on the depth maps the balanced bake wrote (every view shares the intrinsics)
    src = outs["vsao balanced, mesh layers"]
    depth_dir = os.path.join(work, "depth_maps")
    recs = [json.loads(line) for line in open(os.path.join(src, "manifest.jsonl"))]
    for r in recs:
        dst = os.path.join(depth_dir, r["files"]["depth"][0])
        os.makedirs(os.path.dirname(dst), exist_ok=True)
        shutil.copy(os.path.join(src, r["files"]["depth"][0]), dst)
    intrinsics = os.path.join(src, recs[0]["files"]["camera"])
    for preset in ("fast",) if a.smoke else ("fast", "balanced", "accurate"):
        rows.append(ao_row(f"vsao {preset}", depth_dir, work, intrinsics, ["--preset", preset]))
    if not a.smoke:
        rows.append(ao_row("hbao", depth_dir, work, intrinsics, ["--method", "hbao"]))
    vox_ms, all_ms = voxelization_share(src, "balanced", bench.timing.measure)
    print(f"balanced mesh-layer AO of {MESHES[0]}'s {a.views} views: {all_ms:.0f} ms, of which mesh voxelization "
          f"{vox_ms:.0f} ms ({100 * vox_ms / all_ms:.0f}%)")
    meta = dict(size=a.size, views_per_mesh=a.views, meshes=names, voxelization_ms=vox_ms, mesh_ao_ms=all_ms)
    stages = ["startup_s", "load_s", "render_s", "ao_s", "write_s"]
    md = [f"{len(names)} pybullet_data meshes x {a.views} views at {a.size}x{a.size}, "
          f"radius 0.05x; one process per row, wall time from outside.", "",
          bench.table(["command", "setting", "engine", "views", "wall s", "views/s", "start-up s", "load s",
                       "render s", "AO s", "write s"],
                      [[r["command"], r["label"], r["engine"], r["views"], f"{r['wall_s']:.1f}",
                        f"{r['views_per_s']:.2f}", *(f"{r[k]:.1f}" if k in r else "-" for k in stages)]
                       for r in rows])]
    md += ["", f"Mesh voxelization inside `balanced` mesh-layer AO ({MESHES[0]}, {a.views} views, this process): "
               f"{vox_ms:.0f} of {all_ms:.0f} ms ({100 * vox_ms / all_ms:.0f}%).",
           "Rows without a workers count use the default (0 here: 2 cores). With workers >= 1, load and render "
           "run in the render process(es), beside the AO."]
    bench.write(dict(meta=meta, rows=rows), "\n".join(md))
    shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
