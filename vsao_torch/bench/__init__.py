"""The speed/accuracy trade of every AO method against ray tracing (``vsao
bench``, ``benchmarks/trade.py``): timed side by side in one process with the
same threads, scored against a high-spp Embree reference on the same pixels.

- :mod:`.timing`: the timer, peak memory, the machine's description;
- :mod:`.harness`: the one harness of every ``benchmarks/*.py`` script (flags, JSON + markdown);
- :mod:`.trade`: the trade study over the scene suite (every view);
- :mod:`.folds`: the hold-out by scene (k-fold cross-validation over scenes);
- :mod:`.cost`: time and memory against resolution, bins and radius;
- :mod:`.report`: tables and plots from measured rows.
"""
from __future__ import annotations

import json
import os
import shlex
import sys
import time

from ..arguments import add_compute_arguments, apply_compute_arguments
from ..io import atomic_write_text
from .cost import run_cost
from .harness import Benchmark, header
from .folds import DEFAULT_FOLDS, FOLD_SEED, best_by, cross_validate, fixed, scene_folds
from .report import cost_figure, cost_tables, fastest_reaching, pareto_figure, trade_tables
from .timing import Timing, machine_info, measure, peak_memory
from .trade import FAMILIES, LIGHT_SCENES, SIZES, VIEWS, cached_reference, default_settings, run_trade, trade_settings

__all__ = ["trade_settings", "run_trade", "run_cost", "cached_reference", "measure", "peak_memory", "machine_info",
           "fastest_reaching", "trade_tables", "cost_tables", "pareto_figure", "cost_figure", "add_arguments",
           "run", "main", "Benchmark", "scene_folds", "cross_validate", "fixed", "best_by"]

#: ``--smoke``: the smallest trade, in a few seconds (one tiny scene, one view, a low-spp
#: reference, each family's standard setting, no cost study).
SMOKE = dict(scenes=["box_on_plane"], sizes=[(32, 24)], views=[0], ref_spp=16, radius_scales=[1.0],
             skip_cost=True, full=False, quick=False)


def _size(s):
    import argparse

    try:
        w, h = (int(v) for v in s.lower().split("x"))
        if w < 8 or h < 8:
            raise ValueError
    except ValueError:
        raise argparse.ArgumentTypeError(f"a size is WIDTHxHEIGHT (each >= 8), e.g. 640x480; got {s!r}") from None
    return w, h


def add_arguments(p, common: bool = True):
    """The trade's flags on ``p`` (``vsao bench``); ``common=False``: without the ones the
    harness's parser already has (--out, --threads, --device, --repeats, --smoke:
    ``benchmarks/trade.py``)."""
    if common:
        p.add_argument("--out", default="vsao_bench", help="output folder")
        p.add_argument("--repeats", type=int, default=3, help="timed runs per point after the warm-up, at most")
        add_compute_arguments(p, device_note=" (VSAO and the peers; the reference is Embree, on the CPU)")
        p.add_argument("--smoke", action="store_true",
                       help="the smallest trade in a few seconds (box_on_plane at 32x24, view 0, 16-spp reference, "
                            "each family's standard setting, no cost study): a check that it runs, not a measurement")
    p.add_argument("--full", action="store_true",
                   help="the full sweep: 320x240 to 1920x1080, radius x0.5 x1 x2, more settings (many hours on 2 cores)")
    p.add_argument("--scenes", nargs="+", default=None, help="suite scenes (default: the whole suite)")
    p.add_argument("--quick", action="store_true", help=f"six scenes: {' '.join(LIGHT_SCENES)}")
    p.add_argument("--views", nargs="+", type=int, default=list(VIEWS), choices=VIEWS,
                   help="views scored per scene (each setting is timed on the first only)")
    p.add_argument("--families", nargs="+", default=None, choices=FAMILIES,
                   help="only these method families (default: all)")
    p.add_argument("--folds", type=int, default=DEFAULT_FOLDS,
                   help="folds of the hold-out by scene (at most the number of scenes)")
    p.add_argument("--fold-seed", type=int, default=FOLD_SEED, help="seed of the fold assignment")
    p.add_argument("--sizes", nargs="+", type=_size, default=None,
                   help="resolutions WxH (default: 320x240; with --full 320x240 640x480 1280x720 1920x1080)")
    p.add_argument("--radius-scales", nargs="+", type=float, default=None,
                   help="multiply each scene's own radius, which suits its known scale (default: 1; with --full "
                        "0.5 1 2); each is its own case")
    p.add_argument("--ref-spp", type=int, default=1024, help="reference rays per pixel (>= 1024 advised)")
    p.add_argument("--replot", action="store_true",
                   help="measure nothing: rewrite the tables and plots from the JSON files in --out")
    p.add_argument("--skip-trade", action="store_true", help="only the cost study")
    p.add_argument("--skip-cost", action="store_true", help="only the trade study")


class _VsaoBench(Benchmark):
    """``vsao bench``'s harness: its flags parsed by the CLI (add_arguments), its command ``vsao bench ...``."""

    def __init__(self, args, argv):
        super().__init__("trade", out=args.out)
        self.args, self.argv = args, list(argv)

    @property
    def command(self) -> str:
        return shlex.join(["vsao", "bench", *self.argv])


def _cli_argv():
    """``vsao bench``'s own arguments, as typed (for the command that reproduces the run)."""
    argv = sys.argv[1:]
    return argv[argv.index("bench") + 1:] if "bench" in argv else argv


def run(args, bench: Benchmark | None = None) -> int:
    """Run ``vsao bench`` (``benchmarks/trade.py`` passes its harness ``bench``): the trade and
    the cost study, each written through the harness (<out>/trade.{json,md}, cost.{json,md})."""
    if bench is None:
        bench = _VsaoBench(args, _cli_argv())
    if args.smoke:
        vars(args).update(SMOKE, repeats=1)
    apply_compute_arguments(args)  # --device checked, --threads set
    if args.ref_spp < 1:
        raise ValueError(f"--ref-spp must be >= 1, got {args.ref_spp}")
    if args.replot:
        return _replot(args.out)
    os.makedirs(args.out, exist_ok=True)
    t0 = time.perf_counter()
    timing = Timing(args.device, args.repeats)
    if not args.skip_trade:
        if args.scenes and args.quick:
            raise ValueError("--quick names its own scenes: give --scenes or --quick, not both")
        if args.folds < 2:
            raise ValueError(f"--folds must be >= 2, got {args.folds}")
        scenes = args.scenes or (list(LIGHT_SCENES) if args.quick else None)  # None: the whole suite
        sizes = args.sizes or (list(SIZES) if args.full else [(320, 240)])
        scales = args.radius_scales or ([0.5, 1.0, 2.0] if args.full else [1.0])
        if any(not v > 0 for v in scales):
            raise ValueError(f"--radius-scales must be positive, got {scales}")
        rows, meta = run_trade(args.out, scenes, sizes, args.full, args.ref_spp, views=args.views, timing=timing,
                               radius_scales=scales, families=args.families,
                               settings=default_settings() if args.smoke else None)
        meta.update(folds=args.folds, fold_seed=args.fold_seed)
        bench.write(dict(meta, rows=rows), trade_tables(rows, meta))  # the rows and folds, for --replot
        pareto_figure(rows, os.path.join(args.out, "trade_pareto.png"),
                      os.path.join(args.out, "trade_pareto_mean.png"))
    if not args.skip_cost:
        rows, meta = run_cost(args.out, SIZES if args.full else SIZES[:3], timing=timing)
        bench.write(dict(meta, rows=rows), cost_tables(rows, meta), stem="cost")
        cost_figure(rows, os.path.join(args.out, "cost.png"))
    print(f"vsao bench: {time.perf_counter() - t0:.0f} s; wrote {args.out}/", file=sys.stderr)
    return 0


def _replot(out):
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
        atomic_write_text(os.path.join(out, f"{name}.md"), header(data) + "\n\n" + tables(rows, data).strip() + "\n")
        figures(rows)
        found = True
    if not found:
        raise FileNotFoundError(f"--replot: no trade.json or cost.json in {out}")
    print(f"vsao bench: rewrote the tables and plots in {out}/", file=sys.stderr)
    return 0


def main(argv=None, out: str = "vsao_bench", description: str | None = None) -> int:
    """``benchmarks/trade.py``: the trade's flags on the harness's parser; ``out``: the default --out."""
    bench = Benchmark("trade", description or __doc__.split("\n\n")[0], out=out)
    add_arguments(bench.parser, common=False)
    return run(bench.parse(argv), bench)
