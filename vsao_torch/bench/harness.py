"""The one harness every ``benchmarks/*.py`` script runs on: its arguments,
the machine's description, the timer and the JSON + markdown it writes.

A script::

    \"\"\"What it measures (this is its --help text).\"\"\"
    import vsao_torch as vs
    from vsao_torch.bench.harness import Benchmark

    bench = Benchmark("demo_speed", __doc__, repeats=5)
    bench.parser.add_argument("--radius", type=float, default=1.0, help="AO radius (default: %(default)s)")

    def main(argv=None):
        a = bench.parse(argv)                     # sets torch's threads; --smoke: 1 repeat
        w, h = (32, 24) if a.smoke else (320, 240)  # --smoke: the tiniest case
        gb = vs.render_gbuffer(*vs.demo_scene(w, h))
        _, ms, _ = bench.timing.measure(lambda: vs.voxel_ao(gb.depth, gb.normals, gb.K, radius=a.radius))
        md = bench.table(["size", "ms"], [[f"{w}x{h}", f"{ms:.1f}"]])
        bench.write(dict(size=[w, h], ms=ms), md)  # <out>/demo_speed.json and .md

    if __name__ == "__main__":
        main()

Common flags (each with its help and default): ``--out DIR`` (default
``benchmarks/results``: the folder beside the script), ``--threads N``
(torch threads, and so the CPU kernels'; default 2, the figures' setting),
``--device``, ``--repeats N`` (timed runs after one warm-up) and ``--smoke``
(the smallest size, for ``tests/test_benchmarks.py``: the script picks its
tiniest case and finishes in a few seconds; ``--repeats`` becomes 1).

A smoke run never writes into the checked-in results: without ``--out`` it
writes to a fresh temporary folder (printed), so its numbers cannot replace
a real run's.
"""
from __future__ import annotations

import argparse
import datetime
import json
import os
import shlex
import sys
import tempfile
import time

import torch

from ..arguments import DefaultsHelpFormatter, add_compute_arguments
from ..io import atomic_write_text
from .timing import Timing, machine_info

__all__ = ["Benchmark", "DEFAULT_THREADS", "header", "run_child", "save_figure"]

#: torch threads of the checked-in figures (2 cores, the machine they were measured on).
DEFAULT_THREADS = 2


def _script_results_dir(depth: int = 2) -> str:
    """``results`` beside the file of the module that made the Benchmark (its
    ``__file__``), else ``benchmarks/results`` under the working folder."""
    f = sys._getframe(depth).f_globals.get("__file__")
    base = os.path.dirname(os.path.abspath(f)) if f else os.path.join(os.getcwd(), "benchmarks")
    return os.path.join(base, "results")


def header(data: dict) -> str:
    """A results markdown's first line, from its JSON: the machine, and the date and the command where
    recorded (results written before the harness have neither)."""
    line = f"Machine: {data.get('machine', 'not recorded')}."
    if data.get("date"):
        line += f" Date: {data['date']}."
    if data.get("command"):
        line += f" Command: `{data['command']}`."
    return line


class _HelpFormatter(DefaultsHelpFormatter, argparse.RawDescriptionHelpFormatter):
    """The script's docstring as written; each flag's default said once."""


class Benchmark:
    """One benchmark script's harness (see the module docstring).

    ``name``: the results' file stem (``<out>/<name>.json`` and ``.md``);
    ``description``: the --help text (the script's ``__doc__``);
    ``repeats``/``budget_s``/``device``/``threads``: the script's defaults of
    those flags and of :attr:`timing` (``budget_s=None``: always ``repeats``
    timed runs; a number: fewer, at least one, when they would take longer);
    ``devices``: the only --device values the script measures on (e.g.
    ``("cpu",)`` for a CPU kernel's study), None: any torch device.
    """

    def __init__(self, name: str, description: str | None = None, *, repeats: int = 3,
                 budget_s: float | None = None, device: str = "cpu", threads: int = DEFAULT_THREADS,
                 out: str | None = None, devices: tuple[str, ...] | None = None):
        self.name = name
        self.budget_s = budget_s
        self.default_out = out or _script_results_dir()
        self.args = None
        self.argv = None
        self._t0 = time.perf_counter()
        p = argparse.ArgumentParser(prog=f"benchmarks/{name}.py", description=description,
                                    formatter_class=_HelpFormatter)
        p.add_argument("--out", default=None,
                       help=f"folder of {name}.json and {name}.md (default: benchmarks/results; "
                            "with --smoke a fresh temporary folder)")
        add_compute_arguments(p, threads_note="; the figures' setting", threads=threads, device=device,
                              devices=devices)
        p.add_argument("--repeats", type=int, default=repeats,
                       help="timed runs after one warm-up run (default: %(default)s; --smoke: 1)")
        p.add_argument("--smoke", action="store_true",
                       help="the smallest case (tiny images, one scene, one view, 1 repeat), in a few seconds: "
                            "a check that the script runs, not a measurement")
        self.parser = p

    # -- arguments -----------------------------------------------------
    def parse(self, argv=None) -> argparse.Namespace:
        """Parse ``argv`` (default ``sys.argv[1:]``), make the --out folder, set torch's threads, return the args."""
        self.argv = list(sys.argv[1:] if argv is None else argv)
        a = self.parser.parse_args(self.argv)
        if a.repeats < 1:
            self.parser.error(f"--repeats must be >= 1, got {a.repeats}")
        if a.smoke:
            a.repeats = 1
        if a.out is None:
            a.out = tempfile.mkdtemp(prefix=f"{self.name}_smoke_") if a.smoke else self.default_out
        os.makedirs(a.out, exist_ok=True)  # a script may keep caches or work folders there
        torch.set_num_threads(a.threads)
        self.args = a
        return a

    def _need_args(self):
        if self.args is None:
            raise RuntimeError(f"{self.name}: call bench.parse() first")
        return self.args

    @property
    def smoke(self) -> bool:
        return bool(self._need_args().smoke)

    @property
    def out(self) -> str:
        return self._need_args().out

    @property
    def timing(self) -> Timing:
        """The :class:`~vsao_torch.bench.timing.Timing` of the parsed args."""
        a = self._need_args()
        return Timing(a.device, a.repeats, self.budget_s)

    @property
    def command(self) -> str:
        """The command line that reproduces this run (from the repository root)."""
        return shlex.join(["python", f"benchmarks/{self.name}.py", *(self.argv or [])])

    def path(self, filename: str) -> str:
        """``<out>/<filename>``, its folder made: for a script's other files (figures, sub-tables)."""
        p = os.path.join(self.out, filename)
        os.makedirs(os.path.dirname(p), exist_ok=True)
        return p

    # -- output --------------------------------------------------------
    @staticmethod
    def table(headers, rows) -> str:
        """A markdown table: ``headers`` a list of column names, ``rows`` lists of
        cells (str as given, float as ``.4g``, None as empty, anything else ``str``)."""
        def cell(v):
            if v is None:
                return ""
            if isinstance(v, float):
                return f"{v:.4g}"
            return str(v)

        lines = ["| " + " | ".join(map(str, headers)) + " |", "|" + "---|" * len(headers)]
        for r in rows:
            if len(r) != len(headers):
                raise ValueError(f"a row of {len(r)} cells under {len(headers)} headers: {r!r}")
            lines.append("| " + " | ".join(cell(v) for v in r) + " |")
        return "\n".join(lines)

    def write(self, result: dict, markdown: str, stem: str | None = None) -> tuple[str, str]:
        """Write ``<out>/<name>.json`` (machine, date, command, args, smoke, then
        ``result``'s keys) and ``<out>/<name>.md`` (:func:`header`, then
        ``markdown``), each atomically; print the markdown; return both paths.
        ``stem``: another file stem than ``name`` (a tagged variant of the run)."""
        a = self._need_args()
        stem = stem or self.name
        cuda = str(a.device).startswith("cuda") and torch.cuda.is_available()
        data = {"machine": machine_info(a.device if cuda else "cpu"),  # no GPU to name where none is (a smoke run)
                "date": datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M UTC"),
                "command": self.command,
                "args": vars(a), "smoke": bool(a.smoke), **result}
        js, md = self.path(f"{stem}.json"), self.path(f"{stem}.md")
        atomic_write_text(js, json.dumps(data, indent=1, default=str) + "\n")
        atomic_write_text(md, header(data) + "\n\n" + markdown.strip() + "\n")
        print(markdown.strip())
        print(f"{self.name}: {time.perf_counter() - self._t0:.0f} s; wrote {js} and {md}", file=sys.stderr)
        return js, md

    def nothing_measured(self, reason: str):
        """Stop: this machine cannot run the benchmark (no CUDA device, no numba).
        With --smoke: write a result saying so (``"measured": false``) and exit
        0, the script having run as far as it can here; otherwise exit 1 with
        ``reason``, writing nothing, so the checked-in results stay."""
        a = self._need_args()
        if a.smoke:
            self.write(dict(measured=False, reason=reason), f"{reason}: nothing measured.")
            sys.exit(0)
        sys.exit(f"{self.name}: {reason}: nothing measured")


def run_child(cmd, env=None, timeout_s: float = 300) -> dict:
    """Run ``cmd`` (a script that prints one JSON line last) in a fresh process: that JSON, with the
    whole process's wall and CPU seconds (``process_s``, ``process_cpu_s``); ``{"error": ...}`` when it
    fails or runs past ``timeout_s``. For the studies of what a first call costs."""
    import resource
    import subprocess

    r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    t = time.perf_counter()
    try:
        r = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=timeout_s)
    except subprocess.TimeoutExpired:
        return dict(error=f"timed out after {timeout_s} s")
    wall = time.perf_counter() - t
    r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    if r.returncode != 0:
        return dict(error=f"exit {r.returncode}: {r.stderr.strip().splitlines()[-1:]}")
    out = json.loads(r.stdout.strip().splitlines()[-1])
    out.update(process_s=wall, process_cpu_s=(r1.ru_utime + r1.ru_stime) - (r0.ru_utime + r0.ru_stime))
    return out


def save_figure(fig, path, dpi: int = 80) -> None:
    """A matplotlib figure to ``path`` as PNG, atomically (a reader never sees half a file), then closed."""
    import matplotlib.pyplot as plt

    from ..io import atomic_path

    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=dpi, format="png")
    plt.close(fig)
