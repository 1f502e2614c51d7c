"""Mrays/s of the Embree reference against bare embreex on the same rays, in one
process: four suite scenes (view 2, 320x240, each scene's R), spp 64 and 256,
reference_ao with 1 and 2 threads, and one embreex occlusion call over ready
float32 rays (what traversal alone allows). Rays = foreground pixels x spp +
primary rays; medians of --repeats after a warm-up.

    python benchmarks/reference_speed.py [--out benchmarks/results] [--repeats 3]

--smoke: room_corner at 32x24, spp 4, 1 thread.
"""
import sys

import numpy as np

import vsao_torch as vs
from vsao_torch.bench.harness import Benchmark
from vsao_torch.embree import EmbreeScene

SCENES = ("samurai_monastery", "kiva_shelf", "city_block", "room_corner")
SPP = (64, 256)
THREADS = (1, 2)

bench = Benchmark("reference_speed", __doc__, repeats=3, devices=("cpu",))


def main(argv=None):
    a = bench.parse(argv)
    w, h = (32, 24) if a.smoke else (320, 240)
    scenes, spps, threads_ = (("room_corner",), (4,), (1,)) if a.smoke else (SCENES, SPP, THREADS)
    measure = bench.timing.measure
    suite = {s[0]: s for s in vs.scene_suite(w, h, names=scenes)}
    rows = []
    for name in scenes:
        _, mesh, cams, radius = suite[name]
        cam, scene = cams[2], EmbreeScene(mesh)
        for spp in spps:
            r = vs.reference_ao(scene, cam, radius, spp=spp, seed=0)
            fg = int((r.depth > 0).sum())
            rays = fg * spp + cam.width * cam.height
            row = dict(scene=name, faces=len(scene.mesh.faces), spp=spp, rays=rays)
            for threads in threads_:
                _, ms, _ = measure(lambda: vs.reference_ao(scene, cam, radius, spp=spp, seed=0, threads=threads))
                row[f"mrays_{threads}t"] = rays / ms / 1e3
            g = np.random.default_rng(0)
            d = g.normal(size=(fg * spp, 3)).astype(np.float32)
            o = np.zeros_like(d)
            tfar = np.full(len(d), radius, np.float32)
            _, ms, _ = measure(lambda: scene.embree.run(o, d, dists=tfar, query="OCCLUDED"))
            row["mrays_bare"] = fg * spp / ms / 1e3
            rows.append(row)
            print(row, file=sys.stderr)
    md = bench.table(["scene", "triangles", "spp"] + [f"reference, {t} thread{'s' if t > 1 else ''}" for t in threads_]
                     + ["bare embreex (random rays from the origin, 1 call)"],
                     [[r["scene"], r["faces"], r["spp"]] + [f"{r[f'mrays_{t}t']:.1f}" for t in threads_]
                      + [f"{r['mrays_bare']:.1f}"] for r in rows])
    bench.write(dict(rows=rows), f"Mrays/s, view 2 at {w}x{h}, median of {a.repeats} after a warm-up.\n\n{md}")


if __name__ == "__main__":
    main()
