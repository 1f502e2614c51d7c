"""The speed/accuracy trade: every AO method at several settings, timed side
by side in one process with the same threads, scored against a high-spp
Embree reference on the same pixels (``vsao bench``; ``benchmarks/trade.py``).

Two studies:

- **trade**: per scene of :func:`~vsao_torch.scenes.scene_suite` (its
  held-out view 2) and per resolution, every setting of every method family
  (VSAO presets, bins and mesh layers; SSAO, HBAO, GTAO, VBAO sample counts;
  Embree at 1 ... 256 spp) -> time, SSIM, MAE, contact MAE; optionally at
  several multiples of each scene's radius (``--radius-scales``; ``--full``
  runs 0.5, 1 and 2). Output: all
  points as JSON (``trade.json``), Pareto plots (time vs SSIM, log time, one
  curve per family: ``trade_pareto.png`` per scene and resolution,
  ``trade_pareto_mean.png`` the means over scenes), and for SSIM targets the
  fastest setting of each family that reaches them (``trade.md``).
- **cost**: time and peak memory of the default setting of each family
  against resolution, bins and radius, on the built-in scene.

Timing: each point runs once as a warm-up (its output is the one scored),
then is timed ``repeats`` times, or fewer when one run is long (at least one,
about ``budget_s`` seconds in all); the median is reported. VSAO and the
peers are timed from the G-buffer (depth, normals, K) to AO; the G-buffer's
render time is reported apart. Embree's time includes its primary rays (it
needs no G-buffer). Peak memory: on CPU the process's resident set, sampled
every millisecond during one extra run, minus the resident set before it;
on CUDA ``torch.cuda.max_memory_allocated``.
"""
from __future__ import annotations

import json
import os
import platform
import statistics
import sys
import threading
import time

import numpy as np
import torch

__all__ = ["trade_settings", "run_trade", "run_cost", "machine_info", "fastest_reaching", "main"]

TARGETS = (0.90, 0.95, 0.97)
SIZES = ((320, 240), (640, 480), (1280, 720), (1920, 1080))
LIGHT_SCENES = ("room_corner", "city_block", "kiva_shelf", "samurai_monastery")
FAMILIES = ("vsao", "vsao mesh", "ssao", "hbao", "gtao", "vbao", "embree")


def trade_settings(full: bool = False):
    """(family, label, params) for every point of the trade study."""
    s = [("vsao", p, dict(preset=p)) for p in ("fast", "balanced", "accurate")]
    s += [("vsao", f"balanced, {b} bins", dict(preset="balanced", bins=b)) for b in (32, 64, 128, 256)]
    s += [("vsao mesh", p, dict(preset=p)) for p in ("fast", "balanced", "accurate")]
    s += [("ssao", f"{n} samples", dict(samples=n)) for n in ((4, 8, 16, 32, 64) if full else (4, 8, 16, 32))]
    grid = ((2, 4), (4, 8), (8, 12), (12, 16)) if full else ((2, 4), (4, 8), (8, 12))
    s += [(f, f"{d}x{k}", dict(directions=d, steps=k)) for f in ("gtao", "vbao") for d, k in grid]
    s += [("hbao", f"{d}x{k}", dict(directions=d, steps=k))
          for d, k in (((4, 4), (8, 6), (12, 8), (16, 12)) if full else ((4, 4), (8, 6), (12, 8)))]
    s += [("embree", f"{n} spp", dict(spp=n)) for n in (1, 2, 4, 8, 16, 32, 64, 128, 256)]
    return s


def _runner(family, params, gb, mesh, cam, radius, device):
    """A zero-argument callable computing AO (1, 1, H, W) for one setting."""
    from .ao import mesh_voxel_ao, voxel_ao
    from .peers import PEERS
    from .reference import reference_ao

    d, n, K = (t.to(device) for t in (gb.depth, gb.normals, gb.K))
    if family == "vsao":
        return lambda: voxel_ao(d, n, K, radius=radius, **params)
    if family == "vsao mesh":
        return lambda: mesh_voxel_ao(mesh, cam, d, n, K, radius, params["preset"])
    if family == "embree":
        return lambda: reference_ao(mesh, cam, radius, spp=params["spp"], seed=7).ao
    return lambda: PEERS[family](d, n, K, radius=radius, **params)


def _sync(device):
    if str(device).startswith("cuda"):
        torch.cuda.synchronize()


def measure(fn, device="cpu", repeats: int = 3, budget_s: float | None = 3.0):
    """(output of the warm-up run, median ms, all timed ms): ``repeats`` timed
    runs after the warm-up, fewer (at least one) when they would take more
    than ``budget_s`` in all; ``budget_s=None``: always ``repeats``."""
    t = time.perf_counter()
    out = fn()
    _sync(device)
    warm = time.perf_counter() - t
    n = repeats if budget_s is None else int(max(1, min(repeats, budget_s // max(warm, 1e-9))))
    times = []
    for _ in range(n):
        t = time.perf_counter()
        fn()
        _sync(device)
        times.append((time.perf_counter() - t) * 1e3)
    return out, statistics.median(times), times


def _rss_bytes():
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")


def _trim_heap():
    import ctypes
    import gc

    gc.collect()
    try:
        ctypes.CDLL("libc.so.6").malloc_trim(0)
    except (OSError, AttributeError):  # not glibc: the measure is then a lower bound
        pass


def peak_memory(fn, device="cpu") -> float:
    """Peak extra memory of one run of ``fn``, MiB (see the module docstring)."""
    if str(device).startswith("cuda"):
        torch.cuda.synchronize()
        torch.cuda.reset_peak_memory_stats()
        base = torch.cuda.memory_allocated()
        fn()
        torch.cuda.synchronize()
        return (torch.cuda.max_memory_allocated() - base) / 2**20
    _trim_heap()  # give freed heap pages back, or reused pages would hide the run's allocations
    base = _rss_bytes()
    peak = [base]
    stop = threading.Event()

    def sample():
        while not stop.is_set():
            peak[0] = max(peak[0], _rss_bytes())
            time.sleep(0.001)

    th = threading.Thread(target=sample, daemon=True)
    th.start()
    try:
        fn()
    finally:
        stop.set()
        th.join()
    return max(0, peak[0] - base) / 2**20


def machine_info(device="cpu") -> str:
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as f:
            cpu = next(line.split(":", 1)[1].strip() for line in f if line.startswith("model name"))
    except (OSError, StopIteration):
        pass
    s = f"{cpu}, {os.cpu_count()} cores, torch {torch.__version__}, {torch.get_num_threads()} torch threads"
    if str(device).startswith("cuda"):
        s += f", GPU {torch.cuda.get_device_name(device)} (torch methods; Embree on the CPU)"
    else:
        s += ", CPU only"
    return s


def cached_reference(cache, name, view, mesh, cam, radius, spp):
    """The high-spp reference of one suite view (seed 1000 + view), cached as
    .npy under ``cache`` (an interrupted run keeps what it finished).
    Returns (ao (1, 1, H, W), ms spent computing it, 0 when cached)."""
    from .io import _atomic
    from .reference import reference_ao

    key = os.path.join(cache, f"{name}_v{view}_{cam.width}x{cam.height}_R{radius}_spp{spp}.npy")
    if os.path.exists(key):
        return torch.from_numpy(np.load(key)), 0.0
    t = time.perf_counter()
    ref = reference_ao(mesh, cam, radius, spp=spp, seed=1000 + view).ao
    ms = (time.perf_counter() - t) * 1e3
    with _atomic(key) as tmp:
        np.save(tmp, ref.numpy())
    return ref, ms


def run_trade(out_dir, scenes=LIGHT_SCENES, sizes=((320, 240),), full=False, ref_spp=1024, view=2,
              device="cpu", repeats=3, budget_s=3.0, progress=True, radius_scales=(1.0,)):
    """Run the trade study (``scenes=None``: the whole suite); writes
    ``trade.json`` after every scene and size.
    ``radius_scales`` multiply each scene's radius (each scale is its own
    case, with its own reference). Returns (rows, meta)."""
    from tqdm import tqdm

    from .metrics import score
    from .reference import EmbreeScene
    from .render import render_gbuffer
    from .scenes import scene_suite

    cache = os.path.join(out_dir, "cache")
    os.makedirs(cache, exist_ok=True)
    settings = trade_settings(full)
    rows, meta = [], dict(machine=machine_info(device), ref_spp=ref_spp, view=view, device=str(device),
                          repeats=repeats, budget_s=budget_s, full=full)
    bar = tqdm(desc="trade", unit="pt", file=sys.stderr, disable=not progress)
    for w, h in sizes:
        suite = {s[0]: s for s in scene_suite(w, h)}
        scenes = list(suite) if scenes is None else scenes
        bar.total = len(scenes) * len(sizes) * len(radius_scales) * len(settings)
        unknown = [s for s in scenes if s not in suite]
        if unknown:
            raise ValueError(f"unknown scene(s) {unknown}; the suite has {sorted(suite)}")
        for name in scenes:
            _, mesh, cams, base_radius = suite[name]
            cam = cams[view]
            escene = EmbreeScene(mesh)
            gb, render_ms, _ = measure(lambda: render_gbuffer(mesh, cam), "cpu", repeats, budget_s)
            fg = gb.depth > 0
            for scale in radius_scales:
                radius = base_radius * scale
                case = f"{w}x{h}" + ("" if scale == 1 else f", R x{scale:g}")
                ref, ref_ms = cached_reference(cache, name, view, escene, cam, radius, ref_spp)
                for family, label, params in settings:
                    bar.set_postfix_str(f"{case} {name} {family} {label}")
                    fn = _runner(family, params, gb, escene, cam, radius, device)
                    ao, ms, times = measure(fn, device, repeats, budget_s)
                    rows.append(dict(scene=name, size=f"{w}x{h}", case=case, family=family, setting=label, ms=ms,
                                     times_ms=times, radius=radius, fg_px=int(fg.sum()), render_ms=render_ms,
                                     **score(ao.cpu(), ref, fg)))
                    bar.update(1)
                meta.setdefault("reference_ms", {})[f"{name} {case}"] = ref_ms
                _write_json(os.path.join(out_dir, "trade.json"), dict(meta, rows=rows))
    bar.close()
    return rows, meta


def _write_json(path, obj):
    from .io import atomic_write_text

    atomic_write_text(path, json.dumps(obj, indent=1))


def _case(r):
    """A row's case: its size, and its radius scale when not 1."""
    return r.get("case", r["size"])


def _mean_by_setting(rows, size):
    """(family, setting) -> mean SSIM, MAE and ms over the scenes of case ``size``."""
    acc = {}
    for r in rows:
        if _case(r) == size:
            acc.setdefault((r["family"], r["setting"]), []).append(r)
    return {k: dict(ssim=float(np.mean([r["ssim"] for r in v])), mae=float(np.mean([r["mae"] for r in v])),
                    ms=float(np.mean([r["ms"] for r in v])), n=len(v)) for k, v in acc.items()}


def fastest_reaching(means, target):
    """family -> (setting, ms, ssim) of its fastest setting whose mean SSIM >= target, or None."""
    best = {}
    for (family, setting), m in means.items():
        if m["ssim"] >= target and (family not in best or m["ms"] < best[family][1]):
            best[family] = (setting, m["ms"], m["ssim"])
    return best


def trade_tables(rows, meta) -> str:
    sizes = list(dict.fromkeys(_case(r) for r in rows))
    scenes = list(dict.fromkeys(r["scene"] for r in rows))
    md = [f"Machine: {meta['machine']}.", f"Scenes: {', '.join(scenes)} (view {meta['view']}); reference "
          f"{meta['ref_spp']} spp Embree. ms = median after a warm-up (mean over scenes).", ""]
    for size in sizes:
        means = _mean_by_setting(rows, size)
        md += [f"### {size}: fastest setting reaching a mean SSIM", "",
               "| method | " + " | ".join(f"SSIM >= {t:.2f}" for t in TARGETS) + " | best mean SSIM (setting, ms) |",
               "|---" * (len(TARGETS) + 2) + "|"]
        for fam in FAMILIES:
            pts = {k: v for k, v in means.items() if k[0] == fam}
            if not pts:
                continue
            cells = []
            for t in TARGETS:
                hit = fastest_reaching(pts, t).get(fam)
                cells.append(f"{hit[0]}: {hit[1]:.0f} ms" if hit else "not reached")
            (_, bs), bm = max(pts.items(), key=lambda kv: kv[1]["ssim"])
            md.append(f"| {fam} | " + " | ".join(cells) + f" | {bm['ssim']:.3f} ({bs}, {bm['ms']:.0f} ms) |")
        md += ["", f"All settings at {size} (means over scenes):", "", "| method | setting | ms | SSIM | MAE |",
               "|---|---|---|---|---|"]
        for (fam, setting), m in sorted(means.items(), key=lambda kv: (FAMILIES.index(kv[0][0]), kv[1]["ms"])):
            md.append(f"| {fam} | {setting} | {m['ms']:.0f} | {m['ssim']:.4f} | {m['mae']:.4f} |")
        md.append("")
    md += ["Per scene, best SSIM of each family (setting):", "",
           "| scene | size | " + " | ".join(FAMILIES) + " |", "|---" * (len(FAMILIES) + 2) + "|"]
    for size in sizes:
        for scene in scenes:
            cells = []
            for fam in FAMILIES:
                pts = [r for r in rows if r["scene"] == scene and _case(r) == size and r["family"] == fam]
                b = max(pts, key=lambda r: r["ssim"]) if pts else None
                cells.append(f"{b['ssim']:.3f} ({b['setting']})" if b else "-")
            md.append(f"| {scene} | {size} | " + " | ".join(cells) + " |")
    return "\n".join(md) + "\n"


_STYLE = {"vsao": ("C0", "o"), "vsao mesh": ("C9", "D"), "ssao": ("C1", "v"), "hbao": ("C2", "^"),
          "gtao": ("C3", "s"), "vbao": ("C4", "P"), "embree": ("k", "x")}


def _front(pts):
    """The Pareto front of (ms, ssim) points: each faster than every better one."""
    front, best = [], -1.0
    for ms, q in sorted(pts):
        if q > best:
            front.append((ms, q))
            best = q
    return front


def _panel(ax, series, title, legend=False):
    for fam, pts in series.items():
        c, mk = _STYLE[fam]
        ax.scatter([p[0] for p in pts], [p[1] for p in pts], marker=mk, color=c, s=14, alpha=0.45, lw=0)
        f = _front(pts)
        ax.plot([p[0] for p in f], [p[1] for p in f], marker=mk, color=c, ms=4, lw=1.2, label=fam)
    for t in TARGETS:
        ax.axhline(t, color="0.8", lw=0.6, zorder=0)
    ax.set_xscale("log")
    lo = min([q for pts in series.values() for _, q in pts] + [0.9])
    ax.set_ylim(max(0.5, lo - 0.02), 1.0)
    ax.set_title(title, fontsize=9)
    ax.set_xlabel("ms (log)", fontsize=8)
    ax.set_ylabel("SSIM vs reference", fontsize=8)
    ax.tick_params(labelsize=7)
    if legend:
        ax.legend(fontsize=7, loc="lower right")


def _series(rows, size, scene=None):
    if scene is None:
        means = _mean_by_setting(rows, size)
        return {f: [(m["ms"], m["ssim"]) for (g, _), m in means.items() if g == f]
                for f in FAMILIES if any(g == f for g, _ in means)}
    out = {}
    for r in rows:
        if _case(r) == size and r["scene"] == scene:
            out.setdefault(r["family"], []).append((r["ms"], r["ssim"]))
    return {f: out[f] for f in FAMILIES if f in out}


def pareto_figure(rows, path, mean_path=None):
    """Time (log) vs SSIM, one panel per (scene, size): every setting as a
    faint point, each family's Pareto front as a line. ``mean_path``: one
    panel per size of the means over scenes."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from .io import _atomic

    sizes = list(dict.fromkeys(_case(r) for r in rows))
    scenes = list(dict.fromkeys(r["scene"] for r in rows))
    panels = [(size, scene) for size in sizes for scene in scenes]
    cols = min(4, len(panels))
    nrow = -(-len(panels) // cols)
    fig, axes = plt.subplots(nrow, cols, figsize=(4.0 * cols, 3.2 * nrow), squeeze=False)
    for k, ax in enumerate(axes.flat):
        if k < len(panels):
            size, scene = panels[k]
            _panel(ax, _series(rows, size, scene), f"{scene}, {size}", legend=k == 0)
        else:
            ax.axis("off")
    fig.tight_layout()
    with _atomic(path) as tmp:
        fig.savefig(tmp, dpi=75, format="png")
    plt.close(fig)
    if mean_path:
        fig, axes = plt.subplots(1, len(sizes), figsize=(6.0 * len(sizes), 4.2), squeeze=False)
        for ax, size in zip(axes[0], sizes):
            _panel(ax, _series(rows, size), f"mean over {len(scenes)} scenes, {size}", legend=True)
        fig.tight_layout()
        with _atomic(mean_path) as tmp:
            fig.savefig(tmp, dpi=80, format="png")
        plt.close(fig)


# --------------------------------------------------------------- cost


def _cost_methods():
    """Each family's default setting: (family, label, params)."""
    return [("vsao", "fast", dict(preset="fast")), ("vsao", "balanced", dict(preset="balanced")),
            ("ssao", "16 samples", dict(samples=16)), ("hbao", "8x6", dict(directions=8, steps=6)),
            ("gtao", "4x8", dict(directions=4, steps=8)), ("vbao", "4x8", dict(directions=4, steps=8)),
            ("embree", "16 spp", dict(spp=16))]


def run_cost(out_dir, sizes=SIZES[:3], bins=(32, 64, 128, 256, 512), radii=(0.25, 0.5, 1.0, 2.0, 4.0),
             base_size=(320, 240), device="cpu", repeats=3, budget_s=3.0, progress=True):
    """Time and peak memory against resolution (R = 1), bins (VSAO balanced)
    and radius (at ``base_size``), on the built-in scene; writes ``cost.json``."""
    from tqdm import tqdm

    from .reference import EmbreeScene
    from .render import render_gbuffer
    from .scenes import demo_scene

    plan = [("resolution", f"{w}x{h}", (w, h), 1.0, fam, label, p) for w, h in sizes
            for fam, label, p in _cost_methods()]
    plan += [("bins", str(b), base_size, 1.0, "vsao", "balanced", dict(preset="balanced", bins=b)) for b in bins]
    plan += [("radius", str(r), base_size, r, fam, label, p) for r in radii for fam, label, p in _cost_methods()]
    rows, gbs = [], {}
    bar = tqdm(total=len(plan), desc="cost", unit="pt", file=sys.stderr, disable=not progress)
    for axis, x, (w, h), radius, fam, label, p in plan:
        if (w, h) not in gbs:
            mesh, cam = demo_scene(w, h)
            gbs[(w, h)] = (render_gbuffer(mesh, cam), EmbreeScene(mesh), cam)
        gb, escene, cam = gbs[(w, h)]
        bar.set_postfix_str(f"{axis} {x} {fam} {label}")
        fn = _runner(fam, p, gb, escene, cam, radius, device)
        _, ms, times = measure(fn, device, repeats, budget_s)
        mib = peak_memory(fn, device)
        rows.append(dict(axis=axis, x=x, family=fam, setting=label, radius=radius, size=f"{w}x{h}",
                         fg_px=int((gb.depth > 0).sum()), ms=ms, times_ms=times, peak_mib=mib))
        bar.update(1)
    bar.close()
    meta = dict(machine=machine_info(device), device=str(device), scene="built-in (vsao demo)")
    _write_json(os.path.join(out_dir, "cost.json"), dict(meta, rows=rows))
    return rows, meta


def cost_tables(rows, meta) -> str:
    md = [f"Machine: {meta['machine']}. Scene: {meta['scene']}. ms = median after a warm-up; peak = extra "
          "memory during one run (CPU: resident set above its level before the run, sampled every ms, "
          "after returning freed heap pages to the OS).", ""]
    base = next((r["size"] for r in rows if r["axis"] != "resolution"), "")
    for axis, head in (("resolution", "size (R = 1)"), ("bins", f"bins (vsao balanced, {base})"),
                       ("radius", f"radius ({base})")):
        pts = [r for r in rows if r["axis"] == axis]
        xs = list(dict.fromkeys(r["x"] for r in pts))
        methods = list(dict.fromkeys(f"{r['family']} {r['setting']}" for r in pts))
        md += [f"Against {axis}: ms / peak MiB", "", f"| {head} | " + " | ".join(methods) + " |",
               "|---" * (len(methods) + 1) + "|"]
        for x in xs:
            cells = []
            for m in methods:
                r = [q for q in pts if q["x"] == x and f"{q['family']} {q['setting']}" == m]
                cells.append(f"{r[0]['ms']:.0f} / {r[0]['peak_mib']:.0f}" if r else "-")
            fg = next(q["fg_px"] for q in pts if q["x"] == x)
            md.append(f"| {x} ({fg} fg px) | " + " | ".join(cells) + " |")
        md.append("")
    return "\n".join(md) + "\n"


def cost_figure(rows, path):
    """Time (top) and peak memory (bottom) against foreground pixels, bins and radius."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import FuncFormatter

    from .io import _atomic

    plain = FuncFormatter(lambda v, _: f"{v:g}")
    fig, axes = plt.subplots(2, 3, figsize=(13, 6.5))
    for c, axis in enumerate(("resolution", "bins", "radius")):
        pts = [r for r in rows if r["axis"] == axis]
        for m in dict.fromkeys((r["family"], r["setting"]) for r in pts):
            q = [r for r in pts if (r["family"], r["setting"]) == m]
            xs = [r["fg_px"] if axis == "resolution" else float(r["x"]) for r in q]
            col, mk = _STYLE[m[0]]
            ls = "--" if m == ("vsao", "balanced") else "-"
            for row, key in ((0, "ms"), (1, "peak_mib")):
                axes[row, c].plot(xs, [r[key] for r in q], marker=mk, color=col, ls=ls, ms=4, lw=1,
                                  label=f"{m[0]} {m[1]}")
        for row, lab in ((0, "ms"), (1, "peak MiB")):
            ax = axes[row, c]
            if axis == "resolution":
                ax.set_xscale("log")
                ax.set_yscale("log")
            else:
                ax.set_xscale("log", base=2)
                ax.set_ylim(0, 1.15 * max(r["ms" if row == 0 else "peak_mib"] for r in pts))
            ax.xaxis.set_major_formatter(plain)
            ax.xaxis.set_minor_formatter(FuncFormatter(lambda v, _: ""))
            ax.yaxis.set_major_formatter(plain)
            ax.set_xlabel({"resolution": "foreground pixels", "bins": "bins (vsao balanced)",
                           "radius": "radius"}[axis], fontsize=8)
            ax.set_ylabel(lab, fontsize=8)
            ax.tick_params(labelsize=7)
        axes[0, c].set_title(f"cost vs {axis}", fontsize=9)
        axes[0, c].legend(fontsize=6)
    fig.tight_layout()
    with _atomic(path) as tmp:
        fig.savefig(tmp, dpi=75, format="png")
    plt.close(fig)


def _size(s):
    import argparse

    try:
        w, h = (int(v) for v in s.lower().split("x"))
        if w < 8 or h < 8:
            raise ValueError
    except ValueError:
        raise argparse.ArgumentTypeError(f"a size is WIDTHxHEIGHT (each >= 8), e.g. 640x480; got {s!r}") from None
    return w, h


def add_arguments(p):
    p.add_argument("--out", default="vsao_bench", help="output folder (default: ./vsao_bench)")
    p.add_argument("--full", action="store_true",
                   help="the full sweep: every suite scene, 320x240 to 1920x1080, more settings (hours on 2 cores)")
    p.add_argument("--scenes", nargs="+", default=None,
                   help=f"suite scenes (default: {' '.join(LIGHT_SCENES)}; with --full all)")
    p.add_argument("--sizes", nargs="+", type=_size, default=None,
                   help="resolutions WxH (default: 320x240; with --full 320x240 640x480 1280x720 1920x1080)")
    p.add_argument("--radius-scales", nargs="+", type=float, default=None,
                   help="multiply each scene's radius (default 1; with --full 0.5 1 2); each is its own case")
    p.add_argument("--ref-spp", type=int, default=1024, help="reference rays per pixel (>= 1024 advised)")
    p.add_argument("--repeats", type=int, default=3, help="timed runs per point after the warm-up, at most")
    p.add_argument("--device", default="cpu", help="torch device for VSAO and the peers (Embree is CPU)")
    p.add_argument("--threads", type=int, default=None, help="torch threads (default: torch's)")
    p.add_argument("--replot", action="store_true",
                   help="measure nothing: rewrite the tables and plots from the JSON files in --out")
    p.add_argument("--skip-trade", action="store_true", help="only the cost study")
    p.add_argument("--skip-cost", action="store_true", help="only the trade study")


def run(args) -> int:
    from .io import atomic_write_text

    if args.threads:
        torch.set_num_threads(args.threads)
    if args.ref_spp < 1:
        raise ValueError(f"--ref-spp must be >= 1, got {args.ref_spp}")
    if str(args.device).startswith("cuda") and not torch.cuda.is_available():
        raise ValueError(f"--device {args.device}: CUDA is not available to this torch ({torch.__version__})")
    if args.replot:
        return _replot(args.out)
    os.makedirs(args.out, exist_ok=True)
    t0 = time.perf_counter()
    if not args.skip_trade:
        scenes = args.scenes or (None if args.full else list(LIGHT_SCENES))  # None: the whole suite
        sizes = args.sizes or (list(SIZES) if args.full else [(320, 240)])
        scales = args.radius_scales or ([0.5, 1.0, 2.0] if args.full else [1.0])
        if any(not v > 0 for v in scales):
            raise ValueError(f"--radius-scales must be positive, got {scales}")
        rows, meta = run_trade(args.out, scenes, sizes, args.full, args.ref_spp, device=args.device,
                               repeats=args.repeats, radius_scales=scales)
        md = trade_tables(rows, meta)
        atomic_write_text(os.path.join(args.out, "trade.md"), md)
        pareto_figure(rows, os.path.join(args.out, "trade_pareto.png"),
                      os.path.join(args.out, "trade_pareto_mean.png"))
        print(md)
    if not args.skip_cost:
        rows, meta = run_cost(args.out, SIZES if args.full else SIZES[:3], device=args.device,
                              repeats=args.repeats)
        md = cost_tables(rows, meta)
        atomic_write_text(os.path.join(args.out, "cost.md"), md)
        cost_figure(rows, os.path.join(args.out, "cost.png"))
        print(md)
    print(f"vsao bench: {time.perf_counter() - t0:.0f} s; wrote {args.out}/", file=sys.stderr)
    return 0


def _replot(out):
    from .io import atomic_write_text

    found = False
    for name, tables, figures in (("trade", trade_tables, lambda rows: pareto_figure(
            rows, os.path.join(out, "trade_pareto.png"), os.path.join(out, "trade_pareto_mean.png"))),
            ("cost", cost_tables, lambda rows: cost_figure(rows, os.path.join(out, "cost.png")))):
        path = os.path.join(out, f"{name}.json")
        if not os.path.exists(path):
            continue
        try:
            data = json.load(open(path))
            rows = data.pop("rows")
        except (ValueError, KeyError) as e:
            raise ValueError(f"{path}: not a vsao bench result ({e})") from None
        atomic_write_text(os.path.join(out, f"{name}.md"), tables(rows, data))
        figures(rows)
        found = True
    if not found:
        raise FileNotFoundError(f"--replot: no trade.json or cost.json in {out}")
    print(f"vsao bench: rewrote the tables and plots in {out}/", file=sys.stderr)
    return 0


def main(argv=None) -> int:
    import argparse

    p = argparse.ArgumentParser(prog="benchmarks/trade.py", description=__doc__.split("\n\n")[0])
    add_arguments(p)
    return run(p.parse_args(argv))
