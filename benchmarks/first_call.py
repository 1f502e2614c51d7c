"""First-call cost of VSAO in a fresh process: compile and on-disk cache (issue 10).

    nice -n 10 python benchmarks/first_call.py [--out benchmarks/results] [--size 160x120] [--threads N]
        [--cases fast,balanced,accurate,poster,mesh]

Per case, two fresh Python processes: the first with ``NUMBA_CACHE_DIR`` a
new empty folder ("cold": every kernel the call needs is compiled), the
second with the same folder ("warm": compiled code loaded from disk). Each
times ``import vsao_torch`` (torch included) and then the first call:
``voxel_ao`` with the preset (``fast``, ``balanced``, ``accurate``,
``poster``) or ``mesh_voxel_ao`` (``mesh``: ``balanced`` over the built-in
scene's mesh layers), on the built-in scene at a small size (the compile cost
does not depend on it), then a second call for comparison. Wall and CPU
seconds (process-wide, every thread) of each, and of each stage of the first
call, timed where the pipeline looks the stage up (:func:`instrument`). The
G-buffer is rendered once by this parent process and loaded by the children,
so that no GL start-up is charged. The parent also reports each child's whole
process (spawn to exit) from its resource usage.

Targets: import + first call <= 10 s cold, <= 1 s warm.
Writes first_call.json and first_call.md to OUT.

--smoke: the ``fast`` case only, at 32x24 (a cold and a warm child still run).
"""
import argparse
import contextlib
import importlib
import json
import os
import resource
import sys
import tempfile
import time

CASES = ("fast", "balanced", "accurate", "poster", "mesh")
#: A child that runs longer is reported as timed out (seconds).
CHILD_TIMEOUT_S = 300
#: Where the pipeline looks each stage up (module, global name, label): wrapping
#: those names times the stage wherever it is called from.
STAGES = (
    ("vsao_torch.methods.vsao", "resolve_grid", "range fit"),
    ("vsao_torch.methods.vsao", "sensor_inputs", "sensor inputs"),
    ("vsao_torch.methods.vsao", "depth_thickness", "thickness"),
    ("vsao_torch.methods.vsao", "depth_bins", "bin indices"),
    ("vsao_torch.methods.vsao", "pack_bins", "packing"),
    ("vsao_torch.methods.vsao", "march_voxels", "march"),
    ("vsao_torch.methods.vsao", "edge_aware_blur", "blur"),
    ("vsao_torch.methods.vsao", "finish", "finish"),
    ("vsao_torch.methods.poster", "fit_depth_range", "range fit"),
    ("vsao_torch.methods.poster", "depth_bins", "bin indices"),
    ("vsao_torch.methods.poster", "pack_bins", "packing"),
    ("vsao_torch.methods.poster", "box_counts", "box count"),
    ("vsao_torch.kernels", "voxelize_mesh", "mesh layers"),
)


@contextlib.contextmanager
def instrument(enter, leave):
    """Within the block, every stage of :data:`STAGES` calls ``enter(label)``
    before and ``leave(label)`` after it runs (the names are put back after)."""
    saved = []

    def wrap(fn, label):
        def stage(*args, **kwargs):
            enter(label)
            try:
                return fn(*args, **kwargs)
            finally:
                leave(label)
        return stage

    try:
        for mod_name, name, label in STAGES:
            mod = importlib.import_module(mod_name)
            saved.append((mod, name, getattr(mod, name)))
            setattr(mod, name, wrap(getattr(mod, name), label))
        yield
    finally:
        for mod, name, fn in reversed(saved):
            setattr(mod, name, fn)


def cpu_s():
    """CPU seconds of this process, all its threads."""
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def child(case, data, threads):
    """In a fresh process: import, first and second call of ``case`` (stdout: one JSON line)."""
    t, c = time.perf_counter(), cpu_s()
    import vsao_torch as vs
    import_s, import_cpu = time.perf_counter() - t, cpu_s() - c
    import numba
    import torch

    if threads:
        torch.set_num_threads(threads)
        numba.set_num_threads(threads)
    g = torch.load(data)
    d, n, K, radius = g["depth"], g["normals"], g["K"], g["radius"]
    if case == "mesh":
        mesh, cam = vs.demo_scene(d.shape[-1], d.shape[-2])

        def call():
            return vs.mesh_voxel_ao(mesh, cam, d, n, K, radius, "balanced")
    else:
        def call():
            return vs.voxel_ao(d, n, K, radius=radius, preset=case)
    stages = {}  # label -> [wall, cpu] of the first call, summed over its calls
    started = {}

    def enter(label):
        started.setdefault(label, []).append((time.perf_counter(), cpu_s()))

    def leave(label):
        t0, c0 = started[label].pop()
        if not started[label]:  # time a stage once where it nests in itself
            acc = stages.setdefault(label, [0.0, 0.0])
            acc[0] += time.perf_counter() - t0
            acc[1] += cpu_s() - c0

    with instrument(enter, leave):
        t, c = time.perf_counter(), cpu_s()
        call()
        first_s, first_cpu = time.perf_counter() - t, cpu_s() - c
    t = time.perf_counter()
    call()
    print(json.dumps(dict(import_s=import_s, import_cpu_s=import_cpu, first_s=first_s, first_cpu_s=first_cpu,
                          second_s=time.perf_counter() - t, stages=stages,
                          numba_threads=numba.get_num_threads(), torch_threads=torch.get_num_threads())))


def child_run(case, data, cache_dir, threads):
    """This script as a child with ``cache_dir`` as numba's cache: its JSON, plus the whole process's wall
    and CPU seconds."""
    env = dict(os.environ, NUMBA_CACHE_DIR=cache_dir)
    cmd = [sys.executable, os.path.abspath(__file__), "--child", case, "--data", data, "--threads", str(threads)]
    from vsao_torch.bench.harness import run_child  # here: a child times its own import of the package

    return run_child(cmd, env, CHILD_TIMEOUT_S)


def _cell(r, key):
    if "error" in r:
        return r["error"]
    return f"{r[key + '_s']:.2f} ({r[key + '_cpu_s']:.2f})"


def _child_main(argv):
    """A child's own flags, parsed without the harness: importing it imports vsao_torch, which the child times."""
    ap = argparse.ArgumentParser()
    ap.add_argument("--child")
    ap.add_argument("--data")
    ap.add_argument("--threads", type=int, default=0)
    a = ap.parse_args(argv)
    return child(a.child, a.data, a.threads)


def main(argv=None):
    argv = sys.argv[1:] if argv is None else list(argv)
    if "--child" in argv:
        return _child_main(argv)
    import torch

    import vsao_torch as vs
    from vsao_torch.bench.harness import Benchmark

    bench = Benchmark("first_call", __doc__, devices=("cpu",))
    bench.parser.add_argument("--size", default="160x120", help="image size WxH (default: %(default)s)")
    bench.parser.add_argument("--radius", type=float, default=1.0, help="AO radius (default: %(default)s)")
    bench.parser.add_argument("--cases", default=",".join(CASES), help="comma-separated cases (default: %(default)s)")
    a = bench.parse(argv)
    if a.smoke:
        a.size, a.cases = "32x24", "fast"
    cases = [c for c in a.cases.split(",") if c]
    if any(c not in CASES for c in cases):
        raise SystemExit(f"--cases: each of {CASES}, got {cases}")
    w, h = map(int, a.size.split("x"))
    mesh, cam = vs.demo_scene(w, h)
    gb = vs.render_gbuffer(mesh, cam)
    res = dict(size=[w, h], radius=a.radius, cases={})
    with tempfile.TemporaryDirectory(prefix="vsao-first-call-", dir=a.out if a.smoke else None) as tmp:
        data = os.path.join(tmp, "gbuffer.pt")
        torch.save(dict(depth=gb.depth, normals=gb.normals, K=gb.K, radius=a.radius), data)
        for case in cases:
            cache = tempfile.mkdtemp(prefix=f"numba-{case}-", dir=tmp)  # empty: cold
            res["cases"][case] = {label: child_run(case, data, cache, a.threads) for label in ("cold", "warm")}
            print(case, json.dumps(res["cases"][case]), flush=True)
    md = [f"First call in a fresh process, built-in scene {w}x{h}, R = {a.radius:g}, {a.threads} torch and numba "
          "threads. Seconds wall (CPU, all threads). cold: empty numba cache (`NUMBA_CACHE_DIR` a new folder); warm: "
          "a second process with that cache. `mesh`: `mesh_voxel_ao`, balanced.", ""]
    rows = []
    for case, runs in res["cases"].items():
        for label, r in runs.items():
            if "error" in r:
                rows.append([case, label, r["error"], "", "", "", ""])
                continue
            both = f"{r['import_s'] + r['first_s']:.2f} ({r['import_cpu_s'] + r['first_cpu_s']:.2f})"
            rows.append([case, label, _cell(r, "import"), _cell(r, "first"), both, f"{r['second_s']:.3f}",
                         f"{r['process_s']:.2f} ({r['process_cpu_s']:.2f})"])
    md.append(bench.table(["case", "cache", "import vsao_torch", "first call", "import + first call", "second call",
                           "process"], rows))
    labels = sorted({s for runs in res["cases"].values() for r in runs.values() for s in r.get("stages", {})})
    md += ["", "First call by stage, seconds wall (CPU):", "",
           bench.table(["case", "cache", *labels],
                       [[case, label, *(f"{r.get('stages', {})[s][0]:.2f} ({r.get('stages', {})[s][1]:.2f})"
                                        if s in r.get("stages", {}) else "" for s in labels)]
                        for case, runs in res["cases"].items() for label, r in runs.items()])]
    bench.write(res, "\n".join(md))
    failed = [f"{case} {label}" for case, runs in res["cases"].items() for label, r in runs.items() if "error" in r]
    if failed and a.smoke:  # a full run reports a failed child as its result; the smoke test must see it fail
        sys.exit(f"first_call: children failed: {', '.join(failed)}")


if __name__ == "__main__":
    main()
