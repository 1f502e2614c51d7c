"""The screen-space peers fused (numba, kernels.peer_ao) against their torch
oracles (methods.screen.peer_ao_torch), side by side in one process with the
same threads, and ``vsao depth balanced`` in the same run: the built-in
scene at 320x240, each peer at its default setting and a few others. Both
peer paths include the same fused blur; outputs are compared.

Per-sample cost: ns per foreground pixel per D x S (directions x steps;
SSAO: samples), and per fetch (a surface look-up: SSAO one per sample,
HBAO one per step, GTAO and VBAO one per step on each of a slice's two
sides); VSAO's per D x S (rays x steps).

    python benchmarks/peers_speed.py [--out benchmarks/results] [--repeats 5] [--radius 1.0]

--smoke: 32x24, each peer at its default setting only.
"""
import sys

import torch

import vsao_torch as vs
from vsao_torch import kernels
from vsao_torch.bench.harness import Benchmark
from vsao_torch.methods import PEERS
from vsao_torch.methods.screen import edge_aware_blur, finish, peer_ao_torch, prepare

#: (method, setting, D x S, fetches per pixel): the default first.
SETTINGS = [
    ("ssao", dict(samples=16), 16, 16), ("ssao", dict(samples=8), 8, 8), ("ssao", dict(samples=32), 32, 32),
    ("hbao", dict(directions=8, steps=6), 48, 48), ("hbao", dict(directions=4, steps=4), 16, 16),
    ("hbao", dict(directions=16, steps=8), 128, 128),
    ("gtao", dict(directions=4, steps=8), 32, 64), ("gtao", dict(directions=2, steps=4), 8, 16),
    ("gtao", dict(directions=8, steps=8), 64, 128),
    ("vbao", dict(directions=4, steps=8), 32, 64), ("vbao", dict(directions=2, steps=4), 8, 16),
    ("vbao", dict(directions=8, steps=8), 64, 128),
]
#: What the oracle's remaining parameters default to (the methods' own defaults).
DEFAULTS = {"gtao": dict(falloff=0.615), "vbao": dict(thickness=None)}


def oracle(name, depth, normals, K, radius, params):
    """The peer as it ran before the kernels: the torch per-pixel body, then the same fused blur."""
    n, Kb, r = prepare(depth, normals, K, radius, name)
    ao, facing = peer_ao_torch(name, depth, n, Kb, r, **DEFAULTS.get(name, {}), **params)
    return finish(edge_aware_blur(ao, depth, facing, r), depth)


def label(params):
    return "x".join(str(v) for v in params.values())


bench = Benchmark("peers_speed", __doc__, repeats=5, devices=("cpu",))
bench.parser.add_argument("--radius", type=float, default=1.0, help="AO radius (default: %(default)s)")


def main(argv=None):
    a = bench.parse(argv)
    if kernels.BACKEND != "numba":
        bench.nothing_measured("numba is not installed (or VSAO_KERNELS=torch); nothing to compare")
    timing = bench.timing
    w, h = (32, 24) if a.smoke else (320, 240)
    defaults = {}
    for name, params, _, _ in SETTINGS:  # the first setting of each method is its default
        defaults.setdefault(name, params)
    settings = [s for s in SETTINGS if not a.smoke or defaults[s[0]] is s[1]]
    mesh, cam = vs.demo_scene(w, h)
    gb = vs.render_gbuffer(mesh, cam)
    d, n, K, R = gb.depth, gb.normals, gb.K, a.radius
    fg = int((d > 0).sum())
    bal = vs.PRESETS["balanced"]
    _, t_vsao, _ = timing.measure(lambda: vs.voxel_ao(d, n, K, radius=R, preset="balanced"))
    vsao_ds = bal.directions * bal.steps
    rows = []
    for name, params, ds, fetches in settings:
        want, t_torch, _ = timing.measure(lambda: oracle(name, d, n, K, R, params))
        got, t_kernel, _ = timing.measure(lambda: PEERS[name](d, n, K, radius=R, **params))
        rows.append(dict(method=name, setting=label(params), default=params is defaults[name], ds=ds,
                         fetches=fetches, torch_ms=t_torch, kernel_ms=t_kernel, speedup=t_torch / t_kernel,
                         kernel_over_vsao=t_kernel / t_vsao, torch_over_vsao=t_torch / t_vsao,
                         ns_per_ds=t_kernel * 1e6 / (fg * ds), ns_per_fetch=t_kernel * 1e6 / (fg * fetches),
                         torch_ns_per_ds=t_torch * 1e6 / (fg * ds),
                         max_diff=float((got.double() - want.double()).abs().max())))
        print(rows[-1], file=sys.stderr)
    threads = torch.get_num_threads()
    md = [f"{threads} torch threads (the kernels' too). Built-in scene {w}x{h}, R = {R}, {fg} foreground pixels; "
          f"median ms of {a.repeats} after a warm-up, one process. Both peer paths end in the same fused blur.", "",
          f"`vsao depth balanced` ({bal.directions} x {bal.steps}): {t_vsao:.1f} ms, "
          f"{t_vsao * 1e6 / (fg * vsao_ds):.2f} ns per pixel per ray step.", "",
          bench.table(["method", "setting", "D x S", "fetches", "torch oracle ms", "fused kernel ms", "speed-up",
                       "kernel / vsao balanced", "oracle / vsao balanced", "kernel ns/px/(DxS)", "kernel ns/px/fetch",
                       "oracle ns/px/(DxS)", "max diff"],
                      [[r["method"], r["setting"] + (" (default)" if r["default"] else ""), r["ds"], r["fetches"],
                        f"{r['torch_ms']:.1f}", f"{r['kernel_ms']:.1f}", f"{r['speedup']:.1f}x",
                        f"{r['kernel_over_vsao']:.2f}x", f"{r['torch_over_vsao']:.1f}x", f"{r['ns_per_ds']:.2f}",
                        f"{r['ns_per_fetch']:.2f}", f"{r['torch_ns_per_ds']:.1f}", f"{r['max_diff']:.1e}"]
                       for r in rows])]
    bench.write(dict(threads=threads, size=[w, h], radius=R, foreground=fg, vsao_balanced_ms=t_vsao,
                     vsao_ns_per_ds=t_vsao * 1e6 / (fg * vsao_ds), rows=rows), "\n".join(md))


if __name__ == "__main__":
    main()
