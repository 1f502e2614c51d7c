"""Save every method's output on the demo scene and the scene suite, or compare two such files bitwise.

A refactor that must not change results runs this before and after:

    python scripts/snapshot_outputs.py save before.npz      # on the old commit
    python scripts/snapshot_outputs.py save after.npz       # on the new one
    python scripts/snapshot_outputs.py compare before.npz after.npz

Only the flat public API (``vsao_torch.*``) is used, so the same script runs
on both sides. The suite runs at --width x --height (default 120x90) with
every view; the demo at 320x240.
"""
import argparse
import sys
import warnings

import numpy as np
import torch

import vsao_torch as vs


def _methods(gb, mesh, cam, radius):
    d, n, K = gb.depth, gb.normals, gb.K
    out = {
        "poster": lambda: vs.voxel_ao(d, n, K, preset="poster"),
        "poster camera range": lambda: vs.voxel_ao(d, n, K, preset="poster", near=cam.znear, far=cam.zfar),
        "normals_from_depth": lambda: vs.normals_from_depth(d, K),
        "fast, estimated normals": lambda: vs.voxel_ao(d, None, K, radius=radius, preset="fast"),
        "accurate, no blur": lambda: vs.voxel_ao(d, n, K, radius=radius, preset="accurate", blur=False),
        "accurate, camera range": lambda: vs.voxel_ao(d, n, K, radius=radius, preset="accurate",
                                                      near=cam.znear, far=cam.zfar),
        "reference 16 spp": lambda: vs.reference_ao(mesh, cam, radius, spp=16, seed=3).ao,
        "hbao, estimated normals": lambda: vs.hbao(d, None, K, radius=radius),
    }
    for p in ("fast", "balanced", "accurate", "fitted"):
        out[p] = lambda p=p: vs.voxel_ao(d, n, K, radius=radius, preset=p)
        out[f"{p}, mesh layers"] = lambda p=p: vs.mesh_voxel_ao(mesh, cam, d, n, K, radius, p)
    # The soft march's forward (spelled as both sides of a refactor take it:
    # True is deprecated for "soft" since 0.2, still accepted).
    out["balanced, soft"] = lambda: vs.voxel_ao(d, n, K, radius=radius, preset="balanced", differentiable=True)
    out["balanced, mesh layers, soft"] = lambda: vs.mesh_voxel_ao(mesh, cam, d, n, K, radius, "balanced",
                                                                  differentiable=True)
    for name in ("ssao", "hbao", "gtao", "vbao"):
        out[name] = lambda name=name: getattr(vs, name)(d, n, K, radius=radius)
    return out


def save(path, width, height):
    torch.set_num_threads(2)
    warnings.simplefilter("ignore", DeprecationWarning)  # the old spellings, on purpose
    cases = []
    mesh, cam = vs.demo_scene(320, 240)
    cases.append(("demo", mesh, cam, 1.0))
    for name, mesh, cams, radius in vs.scene_suite(width, height):
        cases += [(f"{name} v{v}", mesh, c, radius) for v, c in enumerate(cams)]
    arrays = {}
    for k, (case, mesh, cam, radius) in enumerate(cases):
        gb = vs.render_gbuffer(mesh, cam)
        arrays[f"{case} | depth"] = gb.depth.numpy()
        arrays[f"{case} | normals"] = gb.normals.numpy()
        for method, fn in _methods(gb, mesh, cam, radius).items():
            arrays[f"{case} | {method}"] = fn().detach().cpu().numpy()
        print(f"[{k + 1}/{len(cases)}] {case}", file=sys.stderr)
    np.savez_compressed(path, **arrays)
    print(f"saved {len(arrays)} arrays to {path}")


def compare(a_path, b_path) -> int:
    a, b = np.load(a_path), np.load(b_path)
    keys = sorted(set(a.files) | set(b.files))
    bad = []
    for k in keys:
        if k not in a.files or k not in b.files:
            bad.append(f"{k}: only in {'the first' if k in a.files else 'the second'} file")
        elif a[k].shape != b[k].shape or a[k].dtype != b[k].dtype or a[k].tobytes() != b[k].tobytes():
            diff = np.abs(a[k].astype(np.float64) - b[k].astype(np.float64)) if a[k].shape == b[k].shape else None
            bad.append(f"{k}: differs" + (f" (max |diff| {np.nanmax(diff):.3g}, "
                                          f"{int((diff != 0).sum())} values)" if diff is not None else ""))
    for line in bad:
        print(line)
    print(f"{len(keys) - len(bad)} of {len(keys)} arrays bitwise identical")
    return 1 if bad else 0


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    s = sub.add_parser("save")
    s.add_argument("path")
    s.add_argument("--width", type=int, default=120)
    s.add_argument("--height", type=int, default=90)
    c = sub.add_parser("compare")
    c.add_argument("a")
    c.add_argument("b")
    args = ap.parse_args()
    if args.cmd == "save":
        save(args.path, args.width, args.height)
        return 0
    return compare(args.a, args.b)


if __name__ == "__main__":
    sys.exit(main())
