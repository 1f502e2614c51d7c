"""The command-line pieces several commands share: ``--threads`` and
``--device`` (every command that computes: ``vsao demo``, ``render``,
``bench``, ``bake``, ``ao`` and ``benchmarks/trade.py``) and the help
formatter that states each flag's default. Here, at the bottom of the
package, because ``vsao_torch.bench`` defines ``vsao bench``'s flags and may
not import the command line above it."""
from __future__ import annotations

import argparse
import re

__all__ = ["DefaultsHelpFormatter", "add_compute_arguments", "apply_compute_arguments", "parse_device",
           "positive_int", "positive_float"]

#: What ``--device`` takes: the CPU, or a CUDA device (the first, or by index).
_DEVICE = re.compile(r"cpu|cuda(:\d+)?")


class DefaultsHelpFormatter(argparse.HelpFormatter):
    """Every optional flag's help ends with its default, said once: ``(default: X)`` from the parser,
    unless the help already says its default in words (one that depends on other flags, or on the
    machine); a switch's is ``off``; a required flag says ``(required)``. So a flag's default is
    written in one place, its ``default=``, and the help cannot drift from it."""

    def _get_help_string(self, action):
        text = action.help or ""
        if not action.option_strings or action.default is argparse.SUPPRESS:
            return text
        if action.required:
            return f"{text} (required)"
        if "default" in text or action.default is None:  # said in words (the suite's test asks for it)
            return text
        if action.nargs == 0:  # store_true
            return f"{text} (default: off)"
        value = action.default
        if isinstance(value, (list, tuple)):
            value = " ".join(map(str, value))
        return f"{text} (default: {str(value).replace('%', '%%')})"  # argparse %-formats the help


def parse_device(text: str) -> str:
    """``--device``'s value, checked before any work: ``cpu``, ``cuda`` or ``cuda:N`` that this torch
    reaches; otherwise a ValueError naming the flag, the value and what it takes."""
    if not _DEVICE.fullmatch(str(text)):
        raise ValueError(f"--device {text}: expected cpu or cuda[:N]")
    from .checks import check_device

    try:
        check_device(text, "--device")
    except ValueError as e:  # "`--device` 'cuda': no CUDA device is available ...": keep the reason
        raise ValueError(f"--device {text}: expected cpu or cuda[:N] that this torch reaches; "
                         f"{str(e).split(': ', 1)[-1]}") from None
    return text


def positive_int(s):
    """An argparse ``type``: an int >= 1."""
    v = int(s)
    if v < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {s}")
    return v


def positive_float(s):
    """An argparse ``type``: a float > 0."""
    v = float(s)
    if not v > 0:
        raise argparse.ArgumentTypeError(f"must be > 0, got {s}")
    return v


def add_compute_arguments(parser, device_note: str = "", threads_note: str = "", *, threads: int | None = None,
                          device: str = "cpu", devices: tuple[str, ...] | None = None) -> None:
    """``--threads`` and ``--device``, one definition for every command that computes (and for the
    benchmark scripts, :class:`vsao_torch.bench.harness.Benchmark`).

    Args:
        parser: the command's parser.
        device_note, threads_note: what the command adds to the shared help ("; the reference is
            Embree, on the CPU").
        threads: ``--threads``' default (None: torch's, i.e. the cores; the benchmarks: 2, their figures').
        device: ``--device``'s default.
        devices: the only values ``--device`` takes (a CPU kernel's study: ``("cpu",)``); None: any.
    """
    parser.add_argument("--threads", type=positive_int, default=threads, metavar="N",
                        help="torch threads, which the CPU kernels follow"
                             + (" (default: torch's, i.e. the cores)" if threads is None else "") + threads_note)
    parser.add_argument("--device", default=device, metavar="DEVICE", choices=devices,
                        help=("where the AO runs: cpu or cuda[:N]" if devices is None else
                              f"where the AO runs: {' or '.join(devices)}, the only device this measures") + device_note)


def apply_compute_arguments(args) -> None:
    """Check ``args.device`` (ValueError naming ``--device``) and set torch's threads to ``args.threads``
    if given, before the command does anything."""
    parse_device(args.device)
    if args.threads:
        import torch

        torch.set_num_threads(args.threads)
