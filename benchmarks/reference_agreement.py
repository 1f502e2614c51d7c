"""Cross-check the Embree reference against an independent brute-force tracer
(vsao_torch.testing.bruteforce_ao: its own camera rays, normals and jittered-strata sampler)
on real pybullet_data meshes it was never tuned on, and against analytic cases.

    python benchmarks/reference_agreement.py [--out benchmarks/results]

Prints a table and writes reference_agreement.json and .md to --out.
--smoke: the analytic cases and the bunny at 16x12, 4x4 brute-force strata.
"""
import sys
import time

import numpy as np
import trimesh

from vsao_torch import Camera, as_mesh, look_at, mae, reference_ao
from vsao_torch.bench.harness import Benchmark
from vsao_torch.scenes import pybullet_data_path
from vsao_torch.testing import bruteforce_ao


def on_floor(name):
    m = as_mesh(pybullet_data_path(name))
    m.apply_translation(-m.centroid)
    m.apply_scale(2.0 / max(m.extents))
    floor = trimesh.creation.box((6, 6, 0.02), trimesh.transformations.translation_matrix((0, 0, m.bounds[0, 2] - 0.01)))
    return trimesh.util.concatenate([m, floor])


def analytic():
    rows = []
    quad = trimesh.Trimesh([[-1e4, 0, -1e4], [1e4, 0, -1e4], [1e4, 0, 1e4], [-1e4, 0, 1e4]], [[0, 2, 1], [0, 3, 2]])
    cam = Camera.from_fov(32, 24, 60, look_at((0, 3, 0.1), (0, 0, 0)))
    r = reference_ao(quad, cam, 50.0, spp=256)
    rows.append(("open plane", 1.0, float(r.ao.mean()), r.mean_stderr))
    wall = quad.copy().apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, (0, 0, 1)))
    cam = Camera(1, 1, 100.0, 100.0, 0.5, 0.5, cam_to_world=look_at((1, 2, 0), (1, 0, 0), up=(0, 0, -1)))
    r = reference_ao([quad, wall], cam, 1e6, spp=65536, seed=1)
    rows.append(("floor beside infinite wall", 0.5, float(r.ao.mean()), r.mean_stderr))
    cam = Camera.from_fov(32, 24, 80, look_at((0.5, 0.2, 0.3), (0, -2, 0)))
    r = reference_ao(trimesh.creation.box((4, 4, 4)), cam, 100.0, spp=256)
    rows.append(("inside closed box", 0.0, float(r.ao.mean()), r.mean_stderr))
    return rows


bench = Benchmark("reference_agreement", __doc__, devices=("cpu",))
bench.parser.add_argument("--width", type=int, default=48, help="image width (default: %(default)s)")
bench.parser.add_argument("--height", type=int, default=36, help="image height (default: %(default)s)")
bench.parser.add_argument("--strata", type=int, default=32,
                          help="brute-force rays per pixel = strata^2 (default: %(default)s)")
bench.parser.add_argument("--meshes", nargs="+", default=["bunny.obj", "teddy2_VHACD_CHs.obj"],
                          help="pybullet_data meshes (also known: duck.obj); brute force costs minutes per mesh")
#: --smoke: one mesh, tiny, few brute-force rays.
SMOKE = dict(width=16, height=12, strata=4, meshes=["bunny.obj"])


def main(argv=None):
    a = bench.parse(argv)
    if a.smoke:
        vars(a).update(SMOKE)
    results = {"scenes": [], "analytic": []}
    for name, exact, got, se in analytic():
        print(f"analytic {name:<28} exact {exact:.3f}  reference {got:.5f}  |err| {abs(got - exact):.5f}  "
              f"reported stderr {se:.5f}", file=sys.stderr)
        results["analytic"].append(dict(case=name, exact=exact, reference=got, abs_error=abs(got - exact), stderr=se))
    eyes = {"bunny.obj": (2.2, -2.6, 1.6), "teddy2_VHACD_CHs.obj": (-2.0, -2.4, 1.2), "duck.obj": (2.4, 2.0, 1.4)}
    radius = 0.5
    for name in a.meshes:
        eye = eyes.get(name, (2.2, -2.6, 1.6))
        scene = on_floor(name)
        cam = Camera.from_fov(a.width, a.height, 50, look_at(eye, (0, 0, 0), up=(0, 0, 1)))
        t = time.time()
        ao_b, d_b = bruteforce_ao(scene, cam, radius, strata=a.strata)
        tb = time.time() - t
        t = time.time()
        r = reference_ao(scene, cam, radius, spp=256)
        te = time.time() - t
        fg = (d_b > 0) & (r.depth[0, 0].numpy() > 0)
        row = dict(mesh=name, triangles=len(scene.faces), size=f"{a.width}x{a.height}", radius=radius,
                   fg_pixels=int(fg.sum()), mae=mae(r.ao, ao_b, fg), mean_ao=float(ao_b[fg].mean()),
                   embree_256spp_s=te, bruteforce_s=tb, bruteforce_spp=a.strata ** 2)
        results["scenes"].append(row)
        print(f"{name:<22} {row['triangles']:>6} tris {row['fg_pixels']:>5} px  MAE(Embree 256 spp, brute force "
              f"{a.strata ** 2} spp) = {row['mae']:.4f}  mean AO {row['mean_ao']:.3f}  ({te:.2f} s vs {tb:.0f} s)",
              file=sys.stderr)
    md = bench.table(["mesh (pybullet_data, on a floor)", "triangles", "pixels", "R", "foreground MAE", "mean AO"],
                     [[r["mesh"], r["triangles"], r["fg_pixels"], r["radius"], f"{r['mae']:.4f}", f"{r['mean_ao']:.3f}"]
                      for r in results["scenes"]])
    md += "\n\n" + bench.table(["analytic case", "exact", "reference", "abs error", "reported stderr"],
                               [[r["case"], f"{r['exact']}", f"{r['reference']:.5f}", f"{r['abs_error']:.5f}",
                                 f"{r['stderr']:.5f}"] for r in results["analytic"]])
    bench.write(results, md)


if __name__ == "__main__":
    main()
