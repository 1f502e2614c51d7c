"""CPU strategies for the oriented VSAO march, measured side by side (issue 10):

- ``eager``: :func:`~vsao_torch.methods.vsao.march_voxels_torch`, the readable
  oracle (a Python loop over directions, tensors over pixels x steps);
- ``numba``: :func:`vsao_torch.kernels.march`, the fused per-pixel kernel;
- ``vectorised eager``: :func:`march_vectorised` below, the same math with all
  directions x steps of a chunk of pixels as one tensor expression;
- ``inductor``: that expression under ``torch.compile`` (inductor's C++/OpenMP
  backend), default mode, and ``mode="max-autotune-no-cudagraphs"``;
- ``inductor oracle`` (``--compile-oracle``): ``torch.compile`` of the oracle
  itself, which dynamo breaks at ``nonzero`` and unrolls over directions.

On the built-in scene (R = 1) at 320x240 and 640x480 for every oriented
preset, in one process with the same threads (torch and numba), median of
--repeats after a warm-up; each output is compared with the oracle's (bitwise,
and the largest difference). Then the first call of each strategy in a fresh
process (64x48, ``fast``): with empty on-disk caches (``NUMBA_CACHE_DIR``,
``TORCHINDUCTOR_CACHE_DIR`` pointed at a new folder), and again in a second
fresh process that keeps them; wall and CPU seconds.

numba runs on its ``workqueue`` threading layer here (``NUMBA_THREADING_LAYER``
unless set): its ``omp`` layer (the default where libgomp loads) runs a second
OpenMP runtime (the system libgomp, beside torch's own copy) whose workers spin
after a kernel; on the 2 shared cores, loaded by other jobs, a torch op right
after a numba kernel ran up to 1000x slower, which would be charged to the
eager and inductor timings. ``--numba-omp`` measures the eager march before and
after a numba call on that layer, in a fresh process.

    nice -n 10 python benchmarks/kernel_strategies.py [--out benchmarks/results] [--repeats 3] [--threads N]
        [--sizes 320x240,640x480] [--presets fast,balanced,accurate] [--compile-oracle] [--only NAMES]
        [--skip-first-call] [--numba-omp]

--smoke: 32x24 fast; eager, numba and vectorised eager only (no compiles), no first-call processes.
"""
import os

os.environ.setdefault("NUMBA_THREADING_LAYER", "workqueue")  # why: the module docstring

import argparse  # noqa: E402
import json  # noqa: E402
import math  # noqa: E402
import resource  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402

import torch  # noqa: E402

import vsao_torch as vs  # noqa: E402
from vsao_torch import kernels  # noqa: E402
from vsao_torch.bench import measure  # noqa: E402
from vsao_torch.bench.harness import Benchmark, run_child  # noqa: E402
from vsao_torch.geometry import IN_FRONT  # noqa: E402
from vsao_torch.methods.screen import cosine_directions, foreground_indices, pixel_frame, pixel_noise  # noqa: E402
from vsao_torch.methods.screen import ray_lift  # noqa: E402
from vsao_torch.methods.vsao import STEP_SPAN, march_voxels_torch  # noqa: E402
from vsao_torch.voxel import depth_bins, fit_voxel_range, pack_bins, thickness_bins  # noqa: E402

#: Pixels per call of the vectorised chunk: every chunk is padded to it, so
#: the compiled graph sees one shape for every image size (one compile per
#: preset); 16384 x M x S steps fit in cache once fused (measured faster than
#: 1024 and 4096 at 320x240 fast, equal within noise at accurate).
VEC_CHUNK = 16384
#: The smallest chunk of a small image (its pixels rounded up to a power of two).
MIN_CHUNK = 1024
#: Words a step's bin range can touch (STEP_SPAN = 64 bins).
SPAN_WORDS = 3
#: A subprocess that outlives this is reported as timed out (seconds).
CHILD_TIMEOUT_S = 1800


def march_chunk(table, o, dirs, ts, ts_prev, fx, fy, cx, cy, z, row0, near_b, bin_size, H: int, W: int, NW: int):
    """Visible fraction of the rays of N pixels, all M directions x S steps as
    one expression of (N, M, S) tensors: the oracle's per-direction body with
    the direction loop turned into a tensor axis, every operation in the
    oracle's order (so float64 results are the same bits).

    Args:
        table: (B * H * W * NW,) int32, the voxels pixel-major (word w of
            flat pixel p at p * NW + w).
        o: (N, 3) ray origins; dirs: (N, M, 3) unit directions.
        ts, ts_prev: (N, S) step distances and the previous step's (any value
            at step 0, where the previous depth is the origin's).
        fx, fy, cx, cy, z: (N,) intrinsics and depth of each pixel;
            row0: (N,) int64 first flat pixel of its image; near_b, bin_size: (N,).
        H, W, NW: image size and words per column.
    Returns:
        (N,) float64.
    """
    bins = NW * 32
    d = dirs[:, :, None, :]  # (N, M, 1, 3)
    t = ts[:, None, :]  # (N, 1, S)
    q0 = o[:, None, None, 0] + t * d[..., 0]
    q1 = o[:, None, None, 1] + t * d[..., 1]
    qz = -(o[:, None, None, 2] + t * d[..., 2])
    # The previous step's depth recomputed from its ts (the same bits as the
    # oracle's shifted qz) keeps the expression elementwise: no cat to fuse.
    first = torch.arange(ts.shape[1], device=ts.device) == 0
    prev_z = torch.where(first, -o[:, None, None, 2], -(o[:, None, None, 2] + ts_prev[:, None, :] * d[..., 2]))
    in_front = qz > (IN_FRONT * z)[:, None, None]  # as geometry.project
    qz_safe = torch.where(in_front, qz, torch.ones_like(qz))
    jj = torch.floor(fx[:, None, None] * q0 / qz_safe + cx[:, None, None])
    ii = torch.floor(cy[:, None, None] - fy[:, None, None] * q1 / qz_safe)
    nb, bs = near_b[:, None, None], bin_size[:, None, None]
    bq = torch.floor((qz - nb) / bs)
    bh = torch.floor((0.5 * (prev_z + qz) - nb) / bs)
    lo = torch.minimum(bh, bq)
    hi = torch.maximum(bh, bq)
    lo = torch.maximum(lo, hi - (STEP_SPAN - 1)).clamp(min=0)
    inside = in_front & (ii >= 0) & (ii < H) & (jj >= 0) & (jj < W) & (hi >= 0) & (lo <= bins - 1)
    # Floats are set to 0 before their int conversion off the image: the
    # oracle's row there is its all-zero row, so such a step never hits either.
    zero = torch.zeros_like(lo)
    lo_i = torch.where(inside, lo, zero).long()
    hi_i = torch.where(inside, hi.clamp(max=bins - 1), zero).long()
    pix = row0[:, None, None] + torch.where(inside, ii, zero).long() * W + torch.where(inside, jj, zero).long()
    hit = torch.zeros_like(inside)
    for k in range(SPAN_WORDS):  # bin_range_masks of words lo // 32 + k, in int64 (shift by 32 is safe)
        wd = lo_i // 32 + k
        a = (lo_i - 32 * wd).clamp(0, 32)
        b = (hi_i - 32 * wd + 1).clamp(0, 32)
        mask = ((1 << b) - 1) - ((1 << a) - 1)
        word = table[pix * NW + wd.clamp(max=NW - 1)].long()
        hit = hit | (((word & mask) != 0) & (b > a) & (wd <= NW - 1))  # popcount > 0 is != 0
    blocked = (hit & inside).any(-1)  # (N, M)
    return (~blocked).sum(-1).double() / dirs.shape[1]


def march_vectorised(voxels, near, far, depth, normals, K, radius, directions, steps, chunk_fn=march_chunk,
                     chunk: int = VEC_CHUNK):
    """:func:`march_voxels_torch`'s contract with :func:`march_chunk` (or a
    compiled copy, ``chunk_fn``) per chunk of ``chunk`` foreground pixels,
    the last padded to full size (a smaller image: one chunk of the next
    power of two). The per-pixel set-up (frame, lift, directions, step
    distances) is the oracle's, in eager torch: its sqrt, sin and cos are
    MKL's, which inductor's would not reproduce bitwise."""
    B, NW, H, W = voxels.shape
    bins = NW * 32
    if K.dim() == 2:
        K = K.expand(B, 3, 3)
    table = voxels.permute(0, 2, 3, 1).reshape(-1).contiguous()
    z = depth.double()
    out = torch.full((B * H * W,), float("nan"), dtype=torch.float64, device=depth.device)
    fg = foreground_indices(z)
    # Small images: one chunk of the next power of two (at least MIN_CHUNK), a few shapes in all.
    chunk = min(chunk, max(MIN_CHUNK, 1 << max(fg.numel() - 1, 0).bit_length()))
    for idx in fg.split(chunk):
        n = idx.numel()
        idx_p = torch.cat([idx, idx[:1].expand(chunk - n)]) if n < chunk else idx
        f = pixel_frame(idx_p, H, W, z, normals, K)
        near_b, bin_size = near[f.b], ((far - near) / bins)[f.b]
        o = f.x + ray_lift(f, bin_size, radius, directions, steps)[:, None] * f.n  # as the oracle
        rot, jitter = pixel_noise(f.i, f.j)
        dirs = cosine_directions(directions, 2 * math.pi * rot, f.n)
        ts = radius * (torch.arange(steps, device=z.device, dtype=torch.float64)[None] + jitter[:, None]) / steps
        ts_prev = torch.cat([torch.zeros_like(ts[:, :1]), ts[:, :-1]], 1)
        vis = chunk_fn(table, o, dirs, ts, ts_prev, f.fx, f.fy, f.cx, f.cy, f.z, f.b * (H * W), near_b, bin_size,
                       H, W, NW)
        out[idx] = vis[:n]
    return out.view(B, 1, H, W)


bench = Benchmark("kernel_strategies", __doc__, repeats=3, devices=("cpu",))
ap = bench.parser
ap.add_argument("--compile-oracle", action="store_true",
                help="also time torch.compile(march_voxels_torch) (many minutes of compiling per preset)")
ap.add_argument("--sizes", default="320x240,640x480", help="image sizes WxH, comma-separated (default: %(default)s)")
ap.add_argument("--presets", default="fast,balanced,accurate", help="oriented presets (default: %(default)s)")
ap.add_argument("--only", help="comma-separated strategies to run (eager, the reference, always runs; default: all)")
ap.add_argument("--skip-first-call", action="store_true", help="no first-call processes")
ap.add_argument("--numba-omp", action="store_true", help="measure the omp-layer slow-down of eager torch")
ap.add_argument("--first-call", help=argparse.SUPPRESS)
ap.add_argument("--child-numba-omp", action="store_true", help=argparse.SUPPRESS)
#: --smoke's strategies: nothing that compiles (inductor's first call takes minutes on 2 cores).
SMOKE_STRATEGIES = "numba,vectorised eager"


def strategies(compile_oracle: bool):
    """name -> callable(args) of every strategy timed (compiled ones built lazily by dynamo on first call)."""
    vec = torch.compile(march_chunk, dynamic=False)
    def march_chunk_ma(*args):  # its own code object: dynamo's cache of compiled frames is per code object
        return march_chunk(*args)

    vec_ma = torch.compile(march_chunk_ma, dynamic=False, mode="max-autotune-no-cudagraphs")
    s = {
        "eager": lambda a: march_voxels_torch(*a),
        "numba": lambda a: kernels.march(*a),
        "vectorised eager": lambda a: march_vectorised(*a),
        "inductor": lambda a: march_vectorised(*a, chunk_fn=vec),
        "inductor max-autotune": lambda a: march_vectorised(*a, chunk_fn=vec_ma),
    }
    if compile_oracle:
        oracle = torch.compile(march_voxels_torch)
        s["inductor oracle"] = lambda a: oracle(*a)
    return s


def scene_args(w, h, preset):
    """The march's arguments on the built-in scene at w x h for ``preset`` (R = 1), as benchmarks/kernels_speed.py."""
    mesh, cam = vs.demo_scene(w, h)
    gb = vs.render_gbuffer(mesh, cam)
    p = vs.PRESETS[preset]
    near, far, bins = fit_voxel_range(gb.depth, 1.0, p.bins_per_radius)
    vox = pack_bins(depth_bins(gb.depth, near, far, bins), bins, thickness_bins(0.5, near, far, bins))
    return (vox, near, far, gb.depth, gb.normals, gb.K, 1.0, p.directions, p.steps)


def set_threads(n):
    import numba

    torch.set_num_threads(n)
    numba.set_num_threads(n)


def compare(ref, got):
    """(bitwise equal, largest |difference|) of two march outputs, NaN (background) matched to NaN."""
    a, b = torch.nan_to_num(ref, 7.0), torch.nan_to_num(got, 7.0)
    return bool(torch.equal(a, b)), float((a - b).abs().max())


def cpu_s():
    """CPU seconds of this process and its finished children (the compiler runs; not inductor's pool of
    compile workers, which outlive the call)."""
    return sum(r.ru_utime + r.ru_stime for r in map(resource.getrusage, (resource.RUSAGE_SELF,
                                                                          resource.RUSAGE_CHILDREN)))


def child_first_call(name, threads):
    """In a fresh process: the first and second call of one strategy at 64x48 fast (stdout: JSON)."""
    set_threads(threads)
    args = scene_args(64, 48, "fast")
    fn = strategies(name == "inductor oracle")[name]
    t, c = time.perf_counter(), cpu_s()
    fn(args)
    first, first_cpu = time.perf_counter() - t, cpu_s() - c
    t = time.perf_counter()
    fn(args)
    print(json.dumps(dict(first_s=first, first_cpu_s=first_cpu, second_s=time.perf_counter() - t)))


def child_numba_omp(threads):
    """In a fresh process on numba's omp layer, the voxels packed by torch (VSAO_KERNELS=torch): eager march
    ms before and after one numba march, and the numba march's ms (320x240 fast)."""
    set_threads(threads)
    import numba

    args = scene_args(320, 240, "fast")
    before = measure(lambda: march_voxels_torch(*args), repeats=3, budget_s=None)[1]
    numba_ms = measure(lambda: kernels.march(*args), repeats=3, budget_s=None)[1]
    after = measure(lambda: march_voxels_torch(*args), repeats=3, budget_s=None)[1]
    print(json.dumps(dict(layer=numba.threading_layer(), eager_ms_before=before, eager_ms_after_numba=after,
                          numba_ms=numba_ms)))


def child_run(flags, env, threads):
    """Run this script with ``flags`` in a fresh process: its JSON line, with the process's wall and CPU s."""
    cmd = [sys.executable, os.path.abspath(__file__), *flags, "--threads", str(threads)]
    return run_child(cmd, env, CHILD_TIMEOUT_S)


def first_calls(names, threads):
    """Per strategy: the first call in a fresh process with empty caches ("cold"), then in a second
    fresh process that keeps them ("warm")."""
    out = {}
    for name in names:
        with tempfile.TemporaryDirectory() as numba_cache, tempfile.TemporaryDirectory() as inductor_cache:
            env = dict(os.environ, NUMBA_CACHE_DIR=numba_cache, TORCHINDUCTOR_CACHE_DIR=inductor_cache)
            out[name] = {label: child_run(["--first-call", name], env, threads) for label in ("cold", "warm")}
        print(name, out[name], file=sys.stderr, flush=True)
    return out


def fmt_ms(r, name):
    if name in r.get("error", {}):
        return "failed: " + r["error"][name][:60]
    ms = r["ms"][name]
    return f"{ms:.0f} ({r['ms']['eager'] / ms:.1f}x)"


def markdown(res, names):
    md = [f"Torch and numba threads {res['threads']}; numba threading layer "
          f"{res['numba_layer']}; load average at start {res['load_start']}, at end {res['load_end']}.", "",
          f"Oriented march on the built-in scene (R = 1), ms (speed-up vs eager), median of {res['repeats']} "
          "after a warm-up, all strategies in one process:", "",
          "| size | preset | " + " | ".join(names) + " | equal to the oracle |",
          "|---|---|" + "---|" * (len(names) + 1)]
    for r in res["march"]:
        ran = [n for n in names if n != "eager" and n in r["bitwise"]]
        eq = ", ".join(f"{n}: {'bitwise' if r['bitwise'][n] else 'max diff %.3g' % r['max_diff'][n]}" for n in ran)
        if all(r["bitwise"][n] for n in ran):
            eq = "all that ran: bitwise" if len(ran) < len(names) - 1 else "all bitwise"
        md.append(f"| {r['size']} | {r['preset']} | " + " | ".join(fmt_ms(r, n) for n in names) + f" | {eq} |")
    fc = res.get("first_call")
    if fc:
        md += ["", "First call in a fresh process (64x48, fast; includes compiling and loading the compiler; wall "
                   "s, in brackets CPU s of the process and the compiler runs it waited for), then the second "
                   "call in that process:", "",
               "| strategy | empty caches: first call | second call | caches kept, next process: first call |",
               "|---|---|---|---|"]
        for name, v in fc.items():
            cold, warm = v["cold"], v["warm"]
            if "error" in cold or "error" in warm:
                md.append(f"| {name} | {cold.get('error', '')} | | {warm.get('error', '')} |")
                continue
            md.append(f"| {name} | {cold['first_s']:.2f} s ({cold['first_cpu_s']:.2f}) | {cold['second_s']:.3f} s | "
                      f"{warm['first_s']:.2f} s ({warm['first_cpu_s']:.2f}) |")
    om = res.get("numba_omp")
    if om and "error" not in om:
        md += ["", f"numba on its {om['layer']} layer (a fresh process, 320x240 fast): the eager march takes "
                   f"{om['eager_ms_before']:.0f} ms before any numba kernel ran, "
                   f"{om['eager_ms_after_numba']:.0f} ms after the numba march ran ({om['numba_ms']:.0f} ms there)."]
    return md


def main(argv=None):
    a = bench.parse(argv)
    if a.smoke:
        a.sizes, a.presets, a.only, a.skip_first_call, a.numba_omp = "32x24", "fast", SMOKE_STRATEGIES, True, False
    if a.first_call:
        return child_first_call(a.first_call, a.threads)
    if a.child_numba_omp:
        return child_numba_omp(a.threads)
    if kernels.BACKEND != "numba":
        bench.nothing_measured("numba is not installed (or VSAO_KERNELS=torch); nothing to compare")
    import numba

    set_threads(a.threads)
    fns = strategies(a.compile_oracle)
    names = [n for n in fns if a.only is None or n == "eager" or n in a.only.split(",")]
    res = dict(threads=a.threads, repeats=a.repeats, load_start=" ".join(f"{v:.1f}" for v in os.getloadavg()),
               march=[])
    for w, h in (tuple(int(v) for v in s.split("x")) for s in a.sizes.split(",")):
        for preset in a.presets.split(","):
            args = scene_args(w, h, preset)
            row = dict(size=f"{w}x{h}", preset=preset, ms={}, bitwise={}, max_diff={}, error={})
            ref = None
            for name in names:
                try:
                    got, ms, _ = bench.timing.measure(lambda: fns[name](args))
                except Exception as e:  # a compiler failure is a result too (gcc has crashed on inductor's C++)
                    row["error"][name] = f"{type(e).__name__}: {str(e).strip().splitlines()[0][:200]}"
                    print(f"{w}x{h} {preset} {name}: {row['error'][name]}", file=sys.stderr, flush=True)
                    continue
                ref = got if ref is None else ref
                row["ms"][name] = ms
                row["bitwise"][name], row["max_diff"][name] = compare(ref, got)
                print(f"{w}x{h} {preset} {name}: {ms:.1f} ms, bitwise {row['bitwise'][name]}", file=sys.stderr,
                      flush=True)
            res["march"].append(row)
    res["load_end"] = " ".join(f"{v:.1f}" for v in os.getloadavg())
    res["numba_layer"] = numba.threading_layer()
    if not a.skip_first_call:
        res["first_call"] = first_calls(names, a.threads)
    if a.numba_omp:
        env = dict(os.environ, NUMBA_THREADING_LAYER="omp", VSAO_KERNELS="torch")
        res["numba_omp"] = child_run(["--child-numba-omp"], env, a.threads)
    bench.write(res, "\n".join(markdown(res, names)))


if __name__ == "__main__":
    main()
