"""Mrays/s of the Embree reference against bare embreex on the same rays, in one
process: four suite scenes (view 2, 320x240, each scene's R), spp 64 and 256,
reference_ao with 1 and 2 threads, and one embreex occlusion call over ready
float32 rays (what traversal alone allows). Rays = foreground pixels x spp +
primary rays; medians of --repeats after a warm-up.

    python benchmarks/reference_speed.py [--out benchmarks/results] [--repeats 3]
"""
import argparse
import json
import os

import numpy as np

import vsao_torch as vs
from vsao_torch.bench import machine_info, measure
from vsao_torch.embree import EmbreeScene
from vsao_torch.io import atomic_write_text

SCENES = ("samurai_monastery", "kiva_shelf", "city_block", "room_corner")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", default=os.path.join(os.path.dirname(__file__), "results"))
    ap.add_argument("--repeats", type=int, default=3)
    a = ap.parse_args()
    suite = {s[0]: s for s in vs.scene_suite(320, 240)}
    rows = []
    for name in SCENES:
        _, mesh, cams, radius = suite[name]
        cam, scene = cams[2], EmbreeScene(mesh)
        for spp in (64, 256):
            r = vs.reference_ao(scene, cam, radius, spp=spp, seed=0)
            fg = int((r.depth > 0).sum())
            rays = fg * spp + cam.width * cam.height
            row = dict(scene=name, faces=len(scene.mesh.faces), spp=spp, rays=rays)
            for threads in (1, 2):
                _, ms, _ = measure(lambda: vs.reference_ao(scene, cam, radius, spp=spp, seed=0, threads=threads),
                                   repeats=a.repeats, budget_s=None)
                row[f"mrays_{threads}t"] = rays / ms / 1e3
            g = np.random.default_rng(0)
            d = g.normal(size=(fg * spp, 3)).astype(np.float32)
            o = np.zeros_like(d)
            tfar = np.full(len(d), radius, np.float32)
            _, ms, _ = measure(lambda: scene.embree.run(o, d, dists=tfar, query="OCCLUDED"), repeats=a.repeats,
                               budget_s=None)
            row["mrays_bare"] = fg * spp / ms / 1e3
            rows.append(row)
            print(row)
    machine = machine_info()
    md = [f"Machine: {machine}.", "", "| scene | triangles | spp | reference, 1 thread | reference, 2 threads | "
          "bare embreex (random rays from the origin, 1 call) |", "|---|---|---|---|---|---|"]
    md += [f"| {r['scene']} | {r['faces']} | {r['spp']} | {r['mrays_1t']:.1f} | {r['mrays_2t']:.1f} | "
           f"{r['mrays_bare']:.1f} |" for r in rows]
    os.makedirs(a.out, exist_ok=True)
    atomic_write_text(os.path.join(a.out, "reference_speed.json"), json.dumps(dict(machine=machine, rows=rows), indent=1))
    atomic_write_text(os.path.join(a.out, "reference_speed.md"), "\n".join(md) + "\n")
    print("\n".join(md))


if __name__ == "__main__":
    main()
