"""Every method family at its default setting on a loaded machine: median ms
alone, beside one busy process and beside two, and the slowdown ratios.

A dataset job shares its machine with training and loaders; a method whose
time collapses when one other process runs (torch ops whose worker threads
spin and wait for each other) is slower in practice than its quiet-machine
figure says. The built-in demo scene at 320x240, R = 1, 2 torch threads (the
CPU kernels follow torch's count); the trade's defaults
(`vsao_torch.bench.trade.DEFAULTS`: vsao depth balanced, vsao mesh balanced,
SSAO, HBAO, GTAO, VBAO at their registry defaults, Embree at 64 spp, the spp
whose SSIM matches vsao mesh balanced's).

A busy process is a Python subprocess spinning on arithmetic (one core's
worth of load, as a data loader or a second job): started before each
measurement (and given BUSY_WARMUP_S to start spinning) and killed after it.
On 2 cores, a fair share beside one busy process is 1.5x the time alone
(3 runnable threads on 2 cores), beside two 2x.

    python benchmarks/load_speed.py [--out benchmarks/results] [--repeats 7]

--smoke: 32x24, the first two methods only.
"""
import subprocess
import sys
import time

from vsao_torch import demo_scene, render_gbuffer
from vsao_torch.bench.harness import Benchmark
from vsao_torch.bench.trade import DEFAULTS, runner, trade_settings
from vsao_torch.embree import EmbreeScene

#: Seconds a busy process is given to start spinning before the timing starts.
BUSY_WARMUP_S = 0.3
#: The busy process: pure-Python arithmetic, one core's worth of load.
BUSY_CODE = "x = 0.0\nwhile True:\n    x = (x + 1.000001) * 0.999999\n"
#: Loads measured: busy processes beside the method.
LOADS = (0, 1, 2)


def busy(n):
    """``n`` busy subprocesses, started now."""
    procs = [subprocess.Popen([sys.executable, "-c", BUSY_CODE]) for _ in range(n)]
    if procs:
        time.sleep(BUSY_WARMUP_S)
    return procs


def stop(procs):
    for p in procs:  # our own children, by their handle
        p.kill()
        p.wait()


bench = Benchmark("load_speed", __doc__, repeats=7, devices=("cpu",))
bench.parser.add_argument("--width", type=int, default=320, help="image width (default: %(default)s)")
bench.parser.add_argument("--height", type=int, default=240, help="image height (default: %(default)s)")

def main(argv=None):
    a = bench.parse(argv)
    w, h = (32, 24) if a.smoke else (a.width, a.height)
    mesh, cam = demo_scene(w, h)
    gb = render_gbuffer(mesh, cam)
    escene = EmbreeScene(mesh)
    settings = {(f, label): params for f, label, params in trade_settings()}
    families = list(DEFAULTS.items())[:2] if a.smoke else list(DEFAULTS.items())
    rows = []
    for family, label in families:
        fn = runner(family, settings[(family, label)], gb, escene, cam, 1.0, "cpu")
        fn()  # compile and warm caches alone, so no load pays the first call
        ms = {}
        for n in LOADS:
            procs = busy(n)
            try:
                ms[n] = bench.timing.measure(fn)[1]
            finally:
                stop(procs)
        rows.append(dict(family=family, setting=label, ms={str(n): ms[n] for n in LOADS},
                         slowdown={str(n): ms[n] / ms[0] for n in LOADS if n}))
        print(f"{family} {label}: " + ", ".join(f"{ms[n]:.1f} ms beside {n}" for n in LOADS), file=sys.stderr)
    meta = dict(size=[w, h], threads=a.threads, repeats=a.repeats,
                busy="a Python subprocess spinning on float arithmetic", radius=1.0, scene="demo_scene")
    md = [f"Built-in scene {w}x{h}, R = 1, {a.threads} torch threads; median of {a.repeats} runs after a warm-up, "
          "alone and beside 1 and 2 busy processes (each a Python loop on one core's worth of arithmetic, started "
          "before and killed after each measurement). Fair share on 2 cores: 1.5x beside one, 2x beside two.", "",
          bench.table(["method", "setting", "alone ms", "beside 1 ms", "beside 2 ms", "slowdown beside 1",
                       "slowdown beside 2"],
                      [[r["family"], r["setting"], f"{r['ms']['0']:.1f}", f"{r['ms']['1']:.1f}",
                        f"{r['ms']['2']:.1f}", f"{r['slowdown']['1']:.2f}x", f"{r['slowdown']['2']:.2f}x"]
                       for r in rows])]
    bench.write(dict(meta, rows=rows), "\n".join(md))


if __name__ == "__main__":
    main()
