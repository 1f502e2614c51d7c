"""What ``vsao bake`` (:mod:`.bake`) and ``vsao ao`` (:mod:`.depthmaps`) share:
the checks of their specs, the radius, the output formats and files, which
registry method runs, the AO of a batch and a manifest record.

A check that refuses a value raises :class:`~vsao_torch.errors.ArgumentError`
naming the argument as the library spells it (``radius``, ``depth_scale``);
the ``vsao`` command prints its flag instead (``--radius``, ``--depth-scale``).
"""
from __future__ import annotations

import math
import os
from dataclasses import dataclass

import numpy as np

from .. import io
from ..errors import ArgumentError
from .manifest import package_version

__all__ = ["FORMATS", "Radius", "parse_radius", "resolve_radius", "parse_formats", "check_formats", "check_choice",
           "check_count", "check_device", "check_method", "method_name", "method_kwargs", "registry_ao", "record",
           "channel_files", "write_images", "output_path", "OutsideOutput"]

#: Files a dataset run writes, by format name (normals only as npy and png).
FORMATS = ("npy", "png", "exr")
#: The formats that hold normals (three channels: npy, png); npy when none of them is asked for.
NORMALS_FORMATS = tuple(f.lstrip(".") for f in io.NORMALS_FORMATS)


def parse_radius(text) -> tuple[float, bool]:
    """``"0.3"`` -> (0.3, False): scene units; ``"0.05x"`` -> (0.05, True): a fraction of the bounding-box diagonal."""
    s = str(text).strip()
    relative = s.lower().endswith("x")
    try:
        v = float(s[:-1] if relative else s)
    except ValueError:
        raise ArgumentError("radius", "{arg} {text!r}: expected a distance in scene units (0.3) or a fraction of "
                            "each mesh's bounding-box diagonal (0.05x)", text=text) from None
    if not (math.isfinite(v) and v > 0):
        raise ArgumentError("radius", "{arg} {text!r}: must be > 0", text=text)
    return v, relative


@dataclass(frozen=True)
class Radius:
    """An AO radius, parsed once: ``value`` in scene units, or with ``relative``
    a fraction of each mesh's bounding-box diagonal.

    ``given`` is the radius as it was given (``"0.05x"``, ``" 0.3"``, ``0.3``):
    ``run.json`` records that, so a folder made before this class keeps resuming.
    """

    value: float
    relative: bool
    given: str | float

    @classmethod
    def parse(cls, given) -> Radius:
        """A Radius from text (``"0.3"``, ``"0.05x"``) or a number; refuses anything else, naming ``radius``."""
        return given if isinstance(given, Radius) else cls(*parse_radius(given), given)

    def resolve(self, bounds) -> float:
        """The radius in scene units for a mesh with ``bounds`` ((2, 3) corners)."""
        if not self.relative:
            return self.value
        return self.value * float(np.linalg.norm(np.asarray(bounds, float)[1] - np.asarray(bounds, float)[0]))


def resolve_radius(text, bounds) -> float:
    """The radius in scene units for a mesh with ``bounds`` ((2, 3) corners)."""
    return Radius.parse(text).resolve(bounds)


def parse_formats(text: str) -> tuple[str, ...]:
    """``"npy, png"`` -> ("npy", "png"); checked by :func:`check_formats`."""
    return tuple(f.strip() for f in text.split(",") if f.strip())


def check_formats(formats) -> None:
    bad = [f for f in formats if f not in FORMATS]
    if bad or not formats:
        raise ArgumentError("formats", "{arg} {given}: expected a comma-separated list of {known}",
                            given=",".join(formats), known=", ".join(FORMATS))


def check_choice(argument: str, value, choices, expected: str | None = None) -> None:
    """Refuse ``value`` unless it is one of ``choices`` (``expected``: how the message lists them)."""
    if value not in choices:
        raise ArgumentError(argument, "{arg} {value!r}: expected {expected}", value=value,
                            expected=expected or "one of " + ", ".join(choices))


def check_count(argument: str, value) -> None:
    if int(value) < 1:
        raise ArgumentError(argument, "{arg}: must be >= 1, got {value}", value=value)


def check_device(device) -> None:
    """:func:`vsao_torch.checks.check_device` on a spec's ``device``, its refusal naming the argument."""
    from ..checks import check_device as check

    try:
        check(device, "device")
    except ValueError as e:
        head, tail = str(e).split("`device`", 1)  # check_device names it first, in backticks
        raise ArgumentError("device", "{head}`{arg}`{tail}", head=head, tail=tail) from None


def check_method(method: str, preset: str, methods) -> None:
    """A spec's method (one of ``methods``) and VSAO preset."""
    from ..methods import PRESETS

    check_choice("method", method, methods)
    check_choice("preset", preset, PRESETS)


def method_name(method: str, preset: str, layers: str) -> str:
    """The registry's name of what runs: ``vsao mesh`` for VSAO over every surface layer
    of a mesh (``layers="mesh"``), except ``poster``, which has only the depth map."""
    if method == "vsao" and layers == "mesh" and preset != "poster":
        return "vsao mesh"
    return method


def method_kwargs(method: str, preset: str) -> dict:
    """Keyword arguments of the registry method: the preset, for VSAO only."""
    return {"preset": preset} if method == "vsao" else {}


def registry_ao(spec, x, radius: float):
    """AO of one batch through the method registry, by ``spec.method_name`` (with the spec's preset).

    ``x``: :class:`~vsao_torch.methods.registry.Inputs`. No autograd: a dataset needs none.
    """
    import torch

    from ..methods.registry import METHODS

    with torch.no_grad():
        return METHODS[spec.method_name](x, radius, **method_kwargs(spec.method, spec.preset))


def record(spec, source: dict, status: str, error=None, files=None, radius=None, timings=None) -> dict:
    """A manifest line: ``source`` (``{"mesh": path, "view": v}`` or ``{"depth": path, "view": 0}``),
    ``status`` "ok" or "failed" with its one-line ``error``, the files by channel, the method and the
    spec's settings, the radius in scene units, the package version and the time per stage (ms)."""
    return {**source, "status": status, "error": error, "files": files or {}, "method": spec.method_name,
            "settings": spec.settings(), "radius": radius, "version": package_version(), "timings_ms": timings or {}}


def channel_files(stem: str, channel: str, formats) -> list[str]:
    """``stem_channel.fmt`` for each format; normals only in :data:`NORMALS_FORMATS` (npy if none is asked)."""
    if channel == "normals":
        return [f"{stem}_normals.{f}" for f in formats if f in NORMALS_FORMATS] or [f"{stem}_normals.npy"]
    return [f"{stem}_{channel}.{f}" for f in formats]


class OutsideOutput(OSError):
    """An output path that would resolve outside the output folder (an OSError: a view that cannot be
    written fails alone, as on a full disk)."""


def output_path(out: str, rel: str) -> str:
    """``out/rel``, checked to resolve inside ``out`` (issue 21): a name with ``..`` or an absolute one,
    or a symlinked folder under ``out`` pointing elsewhere, is refused rather than written through."""
    path = os.path.join(out, rel)
    root = os.path.realpath(out)
    # The folder is resolved, not the name: every write is an atomic rename onto the name, which
    # replaces a symlink there rather than writing through it.
    real = os.path.join(os.path.realpath(os.path.dirname(path)), os.path.basename(path))
    if os.path.isabs(rel) or ".." in rel.replace("\\", "/").split("/") or os.path.commonpath([real, root]) != root:
        raise OutsideOutput(f"output {rel} resolves to {real}, outside --out {out}: expected a path inside it")
    return path


def write_images(out: str, files: dict, ao, normals=None, depth=None) -> None:
    """The AO (H, W), and the depth (H, W) and normals (3, H, W) where ``files`` lists them,
    each written atomically to every path (relative to ``out``) of its channel, each checked to
    lie inside ``out`` (:func:`output_path`) before anything is written."""
    from ..io import write_ao, write_depth, write_normals

    paths = {c: [output_path(out, p) for p in files.get(c, ())] for c in ("ao", "depth", "normals")}
    for p in paths["ao"]:
        write_ao(p, ao)
    for p in paths["depth"]:
        write_depth(p, depth, png_mm=p.endswith(".png"))  # PNG depth in millimetres
    for p in paths["normals"]:
        write_normals(p, normals)
