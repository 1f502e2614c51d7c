"""Working memory and cost against radius of VSAO, per pixel.

    python benchmarks/memory.py [--out benchmarks/results] [--size 640x480]

1. Peak extra memory of the whole `voxel_ao` call at 128 bins (depth only;
   the oriented presets and `poster`) and of `mesh_voxel_ao` (bins fitted to
   R as it does: 384 at R = 1), in bytes per pixel of the image beyond the
   inputs (depth, normals, K), and within that call the peak while each
   stage ran (what the earlier stages still hold included; the stages are
   found where the pipeline looks them up, as in benchmarks/first_call.py).
   Then each stage alone on the same inputs (range fit, bin indices,
   packing, march, blur): its own working memory. Peak = resident set above
   its level before the run, sampled every ms, as each stage returns and
   after the call (its result included); lowest of 3 runs. To make the
   resident set follow what is live, glibc is told to return every
   allocation of 64 KiB or more to the system when it is freed (a fixed
   ``M_MMAP_THRESHOLD``; by default glibc raises the threshold after a large
   free, and freed pages stay resident and are reused unseen), and freed
   heap pages are returned before each run. Temporaries that live under a
   millisecond inside a stage can be missed.
2. Time (median of 3 after a warm-up) and peak memory of `balanced` from R / 4
   to 4 R (R = 1 on the built-in scene), bins fitted to R as the preset does.

Writes memory.json and memory.md to OUT. "3 runs" is --repeats.

--smoke: 32x24, `fast` depth-only and mesh-layer calls, R = 1 only.
"""
import ctypes
import functools
import gc
import os
import threading
import time

import vsao_torch as vs
from vsao_torch.bench.harness import Benchmark
from vsao_torch.methods.screen import edge_aware_blur
from vsao_torch.methods.vsao import march_voxels
from vsao_torch.voxel import depth_bins, fit_voxel_range, pack_bins, thickness_bins

from first_call import instrument

RADIUS_SCALES = (0.25, 0.5, 1.0, 2.0, 4.0)
#: glibc's mallopt parameter number of M_MMAP_THRESHOLD, and the threshold set.
M_MMAP_THRESHOLD, MMAP_BYTES = -3, 1 << 16

bench = Benchmark("memory", __doc__, repeats=3, devices=("cpu",))
bench.parser.add_argument("--size", default="640x480", help="image size WxH (default: %(default)s)")


def _mmap_everything_large():
    """Why: the module docstring. False where libc is not glibc (the peaks are then lower bounds)."""
    libc = _libc()
    return libc is not None and bool(libc.mallopt(M_MMAP_THRESHOLD, MMAP_BYTES))


@functools.cache
def _libc():
    try:
        return ctypes.CDLL("libc.so.6")
    except OSError:  # not glibc
        return None


def _trim_heap():
    """Return freed heap pages to the system, so a run's allocations show in the resident set."""
    gc.collect()
    if _libc() is not None:
        _libc().malloc_trim(0)


def _rss():
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")


def stage_peaks(fn):
    """One run of ``fn``: (peak extra bytes of the whole run, {stage: peak extra bytes while it ran}),
    over the resident set before the run; time outside every stage counts as "other"."""
    _trim_heap()
    base = _rss()
    current = ["other"]
    stack = []
    peaks = {}
    stop = threading.Event()
    lock = threading.Lock()

    def note(label):
        with lock:
            peaks[label] = max(peaks.get(label, base), _rss())

    def sample():
        while not stop.is_set():
            note(current[0])
            time.sleep(0.001)

    def enter(label):
        stack.append(label)
        current[0] = label

    def leave(label):
        stack.pop()
        current[0] = stack[-1] if stack else "other"
        note(label)  # the stage's result, however short it ran

    th = threading.Thread(target=sample, daemon=True)
    with instrument(enter, leave):
        th.start()
        try:
            out = fn()
        finally:
            stop.set()
            th.join()
    note("other")  # the call's result, still held
    del out
    per = {k: max(0, v - base) for k, v in peaks.items()}
    return max(per.values(), default=0), per


def _bpx(fn, px, runs):
    """Lowest peak of ``runs`` runs after a warm-up (it compiles), bytes per pixel."""
    fn()
    return min(stage_peaks(fn)[0] for _ in range(runs)) / px


def _whole(fn, px, runs):
    """The run (of ``runs``, after a warm-up) with the lowest whole-call peak: bytes per pixel, whole and by stage."""
    fn()
    runs = [stage_peaks(fn) for _ in range(runs)]
    total, per = min(runs, key=lambda r: r[0])
    return total / px, {k: v / px for k, v in per.items()}


def main(argv=None):
    a = bench.parse(argv)
    mmapped = _mmap_everything_large()
    w, h = (32, 24) if a.smoke else map(int, a.size.split("x"))
    presets = ("fast",) if a.smoke else ("fast", "balanced", "accurate")
    scales = (1.0,) if a.smoke else RADIUS_SCALES
    mesh, cam = vs.demo_scene(w, h)
    gb = vs.render_gbuffer(mesh, cam)
    d, n, K = gb.depth, gb.normals, gb.K
    px = w * h
    rows = []
    calls = [(f"voxel_ao {p}, 128 bins", lambda p=p: vs.voxel_ao(d, n, K, radius=1.0, preset=p, bins=128))
             for p in presets]
    calls.append(("voxel_ao poster, 128 bins", lambda: vs.voxel_ao(d, preset="poster", bins=128)))
    calls += [(f"mesh_voxel_ao {p} (bins fitted)", lambda p=p: vs.mesh_voxel_ao(mesh, cam, d, n, K, 1.0, p))
              for p in presets]
    for what, fn in calls:
        total, per = _whole(fn, px, a.repeats)
        rows.append(dict(what=what, bytes_per_px=total, stages=per))
        print(f"{what}: {total:.1f} B/px; " + ", ".join(f"{k} {v:.1f}" for k, v in per.items()), flush=True)
    cfg = vs.PRESETS["balanced"]
    near, far, _ = fit_voxel_range(d, 1.0, cfg.bins_per_radius)
    k = depth_bins(d, near, far, 128)
    t = thickness_bins(0.5, near, far, 128)
    vox = pack_bins(k, 128, t)
    ao = march_voxels(vox, near, far, d, n, K, 1.0, cfg.directions, cfg.steps)
    alone = []
    for what, fn in (("range fit", lambda: fit_voxel_range(d, 1.0, cfg.bins_per_radius)),
                     ("bin indices", lambda: depth_bins(d, near, far, 128)),
                     ("packing, 128 bins", lambda: pack_bins(k, 128, t)),
                     ("march, balanced", lambda: march_voxels(vox, near, far, d, n, K, 1.0, cfg.directions,
                                                              cfg.steps)),
                     ("blur", lambda: edge_aware_blur(ao, d, n, 1.0))):
        alone.append(dict(what=what, bytes_per_px=_bpx(fn, px, a.repeats)))
    radius_rows = []
    for s in scales:
        bins = fit_voxel_range(d, s, cfg.bins_per_radius)[2]
        for mode, fn in (("depth", lambda: vs.voxel_ao(d, n, K, radius=s, preset="balanced")),
                         ("mesh", lambda: vs.mesh_voxel_ao(mesh, cam, d, n, K, s, "balanced"))):
            _, ms, _ = bench.timing.measure(fn)
            radius_rows.append(dict(radius=s, mode=mode, bins=bins, ms=ms, bytes_per_px=_bpx(fn, px, a.repeats)))
    fg = int((d > 0).sum())
    result = dict(size=[w, h], fg_px=fg, mmap_threshold=MMAP_BYTES if mmapped else None, rows=rows,
                  stages_alone=alone, radius=radius_rows)
    labels = [s for s in ("range fit", "sensor inputs", "thickness", "bin indices", "packing", "march", "blur",
                          "finish", "mesh layers", "box count", "other") if any(s in r["stages"] for r in rows)]
    by_r = {s: {x["mode"]: x for x in radius_rows if x["radius"] == s} for s in scales}
    md = [f"Built-in scene {w}x{h} ({fg} foreground px), R = 1.", "",
          "Peak extra memory, bytes per image pixel, beyond the inputs: the whole call, and within it while each "
          f"stage ran (what earlier stages still hold included; \"other\": between stages). Lowest of {a.repeats} runs.",
          "",
          bench.table(["call", "whole call", *labels],
                      [[r["what"], f"{r['bytes_per_px']:.1f}",
                        *(f"{r['stages'][s]:.1f}" if s in r["stages"] else "" for s in labels)] for r in rows]),
          "", "Each stage alone (its own working memory, result included), bytes per pixel:", "",
          bench.table(["stage", "bytes / px"], [[r["what"], f"{r['bytes_per_px']:.1f}"] for r in alone]),
          "", f"`balanced` against the radius (bins fitted to R): ms (median of {a.repeats}) / bytes per px", "",
          bench.table(["R", "bins", "depth only", "mesh layers"],
                      [[f"{s:g}", r["depth"]["bins"], f"{r['depth']['ms']:.0f} / {r['depth']['bytes_per_px']:.0f}",
                        f"{r['mesh']['ms']:.0f} / {r['mesh']['bytes_per_px']:.0f}"] for s, r in by_r.items()])]
    if not mmapped:
        md += ["", "(glibc's mmap threshold could not be set: the peaks are lower bounds.)"]
    bench.write(result, "\n".join(md))


if __name__ == "__main__":
    main()
