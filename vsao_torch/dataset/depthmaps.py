"""``vsao ao``: the AO channel for depth maps that already exist (RGB-D
datasets), into one folder with a manifest, resumable like ``vsao bake``.

Per map: read it (:func:`vsao_torch.io.read_depth`: 16-bit PNG with a scale,
EXR, npy; holes, 0, are background), check it against the intrinsics, take
its normals from ``--normals`` or estimate them from the depth
(:func:`vsao_torch.normals_from_depth`); maps of one size go through the AO
operator as one batch; each map's AO is written beside its mirrored name,
``DIR/<path under the input folder, no suffix>_ao.<fmt>``, and one manifest
line (``depth``: the input path, ``view`` 0) is appended after its files.

Choices, and why:

- Intrinsics default to the OpenCV convention (pixel centres at integers,
  +Y down, +Z forward), which TUM RGB-D (cx = 319.5 for 640 columns),
  ScanNet's ``intrinsic_depth.txt`` and Replica's renders (cx = 599.5 for
  1200) give; they are converted once, here, to the conventions' (cx + 0.5,
  cy + 0.5). A camera.json is the conventions' own file, so it defaults to
  ``opengl``. (NYU's MATLAB toolbox counts pixels from 1: its cx - 1 is OpenCV's.)
- ``--radius`` is in scene units only (the depth's units after
  ``--depth-scale``: metres for millimetre PNGs). Depth maps of one sequence
  share a metric scale; a radius relative to each map (its depth range, say)
  would change the AO's scale from frame to frame of one sequence.
- A map's AO does not depend on which maps share its batch (the operators
  treat batch members independently), so a resumed run, which batches what
  is left, writes the bytes an uninterrupted one writes.
"""
from __future__ import annotations

import json
import math
import os
import time
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from ..checks import FOCAL_RANGE
from ..errors import ArgumentError, ArgumentPathError, one_line
from ..io import DEPTH_FORMATS, NORMALS_FORMATS, read_depth, read_normals, read_text
from .core import (Radius, channel_files, check_choice, check_count, check_device, check_formats, check_method,
                   method_kwargs, method_name, parse_formats, record, registry_ao, write_images)
from .inputs import expand_inputs, select_shard
from .manifest import Manifest, RunLog, check_run_settings, device_kind, file_checksums, sweep_temporaries

__all__ = ["AoSpec", "Intrinsics", "ao_depth_maps", "depth_inputs", "load_intrinsics", "intrinsics_from_args",
           "parse_ao_radius", "spec_from_args", "map_files", "read_map", "AO_METHODS", "CONVENTIONS", "NOT_DEPTH"]

#: Methods that need only depth (and normals): VSAO over the depth map (any preset) and the screen-space peers.
AO_METHODS = ("vsao", "ssao", "hbao", "gtao", "vbao")
CONVENTIONS = ("opencv", "opengl")
#: What a folder or a glob of depth maps leaves out by default: the channels ``vsao bake`` writes
#: beside its ``<view>_depth.*`` with a depth map's suffix, and ``vsao ao`` beside its input (AO,
#: normals), so a run over a bake's folder takes its depth maps only (its cameras are .json).
NOT_DEPTH = tuple(f"*_{channel}.*" for channel in ("ao", "normals"))
#: OpenCV puts pixel centres at integers, the conventions at + 0.5.
OPENCV_PIXEL_SHIFT = 0.5
#: Normals of more than this share of a map's foreground facing away from the
#: camera mean the wrong --convention (OpenCV normals read as OpenGL, or the
#: reverse), not a real surface: a depth camera sees fronts.
MAX_BACK_FACING = 0.5
#: A given normal shorter than this is no normal (a hole in the normal map, or
#: a PNG's zero code); quantised unit normals are far longer.
MIN_NORMAL_LENGTH = 0.5


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics in the conventions' pixel coordinates (centres at + 0.5).

    ``width`` and ``height`` are None when the source does not give them;
    then a map's size is checked only against the principal point.
    """

    fx: float
    fy: float
    cx: float
    cy: float
    width: int | None = None
    height: int | None = None

    def __post_init__(self):
        for k in ("fx", "fy"):
            v = getattr(self, k)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"intrinsics: '{k}' must be a positive focal length in pixels, got {v!r}")
            if not FOCAL_RANGE[0] <= v <= FOCAL_RANGE[1]:  # the operators' own range (float32 projections)
                raise ValueError(f"intrinsics: '{k}' must lie in [{FOCAL_RANGE[0]:g}, {FOCAL_RANGE[1]:g}] pixels, "
                                 f"got {v!r}")
        for k in ("cx", "cy"):
            v = getattr(self, k)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and abs(v) <= FOCAL_RANGE[1]):
                raise ValueError(f"intrinsics: '{k}' must be a finite number of pixels (at most "
                                 f"{FOCAL_RANGE[1]:g} from the corner), got {v!r}")
        for k in ("width", "height"):
            v = getattr(self, k)
            if v is not None and (isinstance(v, bool) or int(v) != v or v < 1):
                raise ValueError(f"intrinsics: '{k}' must be a positive integer, got {v!r}")

    def K(self):
        """(3, 3) float32 tensor."""
        import torch

        return torch.tensor([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]], dtype=torch.float32)

    def check_size(self, height: int, width: int, where: str) -> None:
        """Refuse a map these intrinsics were not made for."""
        if self.width is not None and (width, height) != (self.width, self.height):
            raise ValueError(f"{where}: {width}x{height} pixels, but the intrinsics are for "
                             f"{self.width}x{self.height}")
        if not (0 < self.cx < width and 0 < self.cy < height):
            raise ValueError(f"{where}: the principal point ({self.cx:g}, {self.cy:g}) lies outside the "
                             f"{width}x{height} map (intrinsics for another size?)")


def _from_opencv(fx, fy, cx, cy, width, height, convention) -> Intrinsics:
    shift = OPENCV_PIXEL_SHIFT if convention == "opencv" else 0.0
    return Intrinsics(float(fx), float(fy), float(cx) + shift, float(cy) + shift, width, height)


def _matrix_intrinsics(K, where) -> tuple:
    """(fx, fy, cx, cy) of a 3x3 K, or of a 4x4 whose top-left 3x3 is one (ScanNet's intrinsic_depth.txt)."""
    K = np.asarray(K, dtype=np.float64)
    if K.shape == (4, 4):
        K = K[:3, :3]
    if K.shape != (3, 3) or not np.isfinite(K).all():
        raise ValueError(f"{where}: expected a finite 3x3 (or 4x4) intrinsics matrix, got shape {K.shape}")
    if K[0, 1] != 0 or K[1, 0] != 0 or not np.array_equal(K[2], [0, 0, 1]):
        raise ValueError(f"{where}: expected [[fx, 0, cx], [0, fy, cy], [0, 0, 1]] (no skew), got {K.tolist()}")
    return K[0, 0], K[1, 1], K[0, 2], K[1, 2]


def load_intrinsics(path, convention: str | None = None) -> tuple[Intrinsics, str]:
    """Intrinsics from a file, converted to the conventions' pixel coordinates.

    Args:
        path: a camera.json (the conventions'), a JSON object with ``fx``,
            ``fy``, ``cx``, ``cy`` (and optionally ``width``, ``height``), a
            JSON 3x3 list, or a text file holding a 3x3 K (or a 4x4 whose
            top-left 3x3 is K, as ScanNet's ``intrinsic_depth.txt``).
        convention: the file's pixel convention, ``opencv`` (centres at
            integers) or ``opengl`` (the conventions'); None: ``opengl`` for a
            camera.json, ``opencv`` for everything else.

    Returns:
        (intrinsics, the convention used).
    """
    path = os.fspath(path)
    where = f"--intrinsics {path}"
    text = read_text(path, where, INTRINSICS_FILE)
    try:
        data = json.loads(text)
    except (ValueError, RecursionError):
        data = None
    if isinstance(data, dict) and "cam_to_world" in data:  # a camera.json; its reader names what is wrong
        from ..camera import camera_from_dict

        cam = camera_from_dict(data, where)
        convention = convention or "opengl"
        return _from_opencv(cam.fx, cam.fy, cam.cx, cam.cy, cam.width, cam.height, convention), convention
    convention = convention or "opencv"
    if isinstance(data, dict):
        missing = [k for k in ("fx", "fy", "cx", "cy") if k not in data]
        if missing:
            raise ValueError(f"{where}: missing key(s) {', '.join(missing)}; expected fx, fy, cx, cy "
                             f"(and optionally width, height), or a camera.json")
        if ("width" in data) != ("height" in data):
            raise ValueError(f"{where}: give both 'width' and 'height', or neither")
        bad = [k for k in ("fx", "fy", "cx", "cy") if not _is_number(data[k])]
        if bad:  # JSON true, "30" or null is no focal length (float() would take the first two)
            raise ValueError(f"{where}: fx, fy, cx, cy must be numbers, got {', '.join(f'{k}={data[k]!r}' for k in bad)}")
        vals = [data[k] for k in ("fx", "fy", "cx", "cy")]
        size = [data.get(k) for k in ("width", "height")]
        bad = [f"{k}={v!r}" for k, v in zip(("width", "height"), size) if v is not None and not _is_int(v)]
        if bad:
            raise ValueError(f"{where}: width and height must be positive integers, got {', '.join(bad)}")
        return _named(where, lambda: _from_opencv(*vals, *size, convention)), convention
    if data is None:
        if not text.strip():
            raise ValueError(f"{where}: the file is empty; expected {INTRINSICS_FILE}")
        try:
            data = np.loadtxt(text.splitlines(), ndmin=2)
        except ValueError:
            raise ValueError(f"{where}: neither JSON nor a text matrix of numbers; expected {INTRINSICS_FILE}") from None
    elif not (isinstance(data, list) and data and all(isinstance(r, list) and len(r) == len(data[0])
                                                      and all(_is_number(x) for x in r) for r in data)):
        raise ValueError(f"{where}: expected {INTRINSICS_FILE}, got JSON {type(data).__name__}")
    return _named(where, lambda: _from_opencv(*_matrix_intrinsics(data, where), None, None, convention)), convention


#: What an intrinsics file holds, for the errors that name it.
INTRINSICS_FILE = ("a camera.json, a JSON object with fx, fy, cx, cy (optionally width, height), or a text 3x3 K "
                   "(or 4x4, as ScanNet's intrinsic_depth.txt)")


def _is_number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _is_int(v) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _named(where: str, make):
    """``make()``, its refusal (a singular K, fx = 0, a NaN) naming the file: the checks name only ``intrinsics``."""
    try:
        return make()
    except (ValueError, OverflowError) as e:  # OverflowError: a JSON integer past float's range
        msg = str(e)
        raise ValueError(msg if msg.startswith(where) else f"{where}: {msg.removeprefix('intrinsics: ')}") from None


def intrinsics_from_args(args) -> tuple[Intrinsics, str]:
    """``--intrinsics FILE`` or ``--fx --fy --cx --cy`` (one of the two), with ``--convention``."""
    given = {k: getattr(args, k) for k in ("fx", "fy", "cx", "cy") if getattr(args, k) is not None}
    if args.intrinsics and given:
        raise ValueError(f"give --intrinsics or --fx/--fy/--cx/--cy, not both (got --intrinsics and "
                         f"{', '.join('--' + k for k in given)})")
    if args.intrinsics:
        return load_intrinsics(args.intrinsics, args.convention)
    missing = [f"--{k}" for k in ("fx", "fy", "cx", "cy") if k not in given]
    if missing:
        raise ValueError(f"intrinsics: give --intrinsics FILE, or all of --fx --fy --cx --cy (missing "
                         f"{' '.join(missing)})")
    convention = args.convention or "opencv"
    return _named("--fx --fy --cx --cy", lambda: _from_opencv(given["fx"], given["fy"], given["cx"], given["cy"],
                                                             None, None, convention)), convention


def parse_ao_radius(text) -> float:
    """The radius in scene units; a fraction (``0.05x``) is refused, with the reason."""
    radius = Radius.parse(text)
    if radius.relative:
        raise ArgumentError("radius", "{arg} {text!r}: vsao ao takes a distance in the depth's units (metres for "
                            "millimetre PNGs), not a fraction: a radius relative to each map would change the AO's "
                            "scale from frame to frame of one sequence", text=text)
    return radius.value


@dataclass(frozen=True)
class AoSpec:
    """What ``vsao ao`` computes per map; every field but ``device`` and ``batch`` goes into ``run.json``.

    radius: scene units (the depth's units after ``depth_scale``).
    method: one of :data:`AO_METHODS` (``vsao``: any preset, over the depth
    map). depth_scale: stored value / depth_scale = depth (None: 1000 for
    PNG, 1 for float files). normals: a folder mirroring the depth tree, or
    None to estimate normals from depth. convention: of the intrinsics and
    the given normals. formats: of "npy", "png", "exr" for the AO (normals:
    npy and png).
    """

    radius: float
    intrinsics: Intrinsics
    convention: str = "opencv"
    method: str = "vsao"
    preset: str = "balanced"
    formats: tuple = ("npy",)
    depth_scale: float | None = None
    normals: str | None = None
    write_normals: bool = False
    device: str | None = None
    batch: int = 16

    def __post_init__(self):
        check_device(self.device)
        if not (isinstance(self.radius, (int, float)) and math.isfinite(self.radius) and self.radius > 0):
            raise ArgumentError("radius", "{arg} {radius!r}: must be a positive distance in scene units",
                                radius=self.radius)
        check_method(self.method, self.preset, AO_METHODS)
        check_choice("convention", self.convention, CONVENTIONS)
        check_formats(self.formats)
        if self.depth_scale is not None and not (math.isfinite(self.depth_scale) and self.depth_scale > 0):
            raise ArgumentError("depth_scale", "{arg} {scale!r}: must be > 0 (stored value / scale = depth)",
                                scale=self.depth_scale)
        if self.normals is not None and not os.path.isdir(self.normals):
            raise ArgumentPathError("normals", "{arg} {folder}: no such folder", folder=self.normals)
        check_count("batch", self.batch)

    def settings(self) -> dict:
        """What must match for a folder to be resumed: everything that changes the bytes written."""
        s = {"command": "ao", "radius": self.radius, "method": self.method, "formats": list(self.formats),
             "intrinsics": {k: getattr(self.intrinsics, k) for k in ("fx", "fy", "cx", "cy", "width", "height")},
             "convention": self.convention, "depth_scale": self.depth_scale, "normals": self.normals,
             "write_normals": self.write_normals,
             "device": device_kind(self.device)}
        if self.method == "vsao":
            s["preset"] = self.preset
        return s

    @property
    def method_name(self) -> str:
        """The registry's name of what runs (VSAO over the depth map: ``vsao``)."""
        return method_name(self.method, self.preset, "depth")

    @property
    def method_kwargs(self) -> dict:
        return method_kwargs(self.method, self.preset)


def map_files(name: str, spec: AoSpec) -> dict:
    """The paths (relative to the output folder) a map's record lists, by channel."""
    channels = ("ao", "normals") if spec.write_normals else ("ao",)
    return {c: channel_files(name, c, spec.formats) for c in channels}


def _normals_path(folder, name, depth_path) -> str:
    """The normals file mirroring a depth map: ``folder/<name>.npy`` or ``.png`` (npy first)."""
    for ext in NORMALS_FORMATS:
        p = os.path.join(folder, name + ext)
        if os.path.isfile(p):
            return p
    raise FileNotFoundError(f"depth map {depth_path}: no normals file {os.path.join(folder, name)}"
                            f"{{{','.join(NORMALS_FORMATS)}}} under --normals")


def read_map(path: str, name: str, spec: AoSpec):
    """One depth map and its given normals, checked; errors are one line naming the file.

    Returns:
        (depth (H, W) float32 with holes 0, normals (3, H, W) float32 in the
        conventions' axes, or None to estimate them from depth).
    """
    depth = read_depth(path, spec.depth_scale)
    where = f"depth map {path}"
    H, W = depth.shape
    from ..checks import check_pixels

    check_pixels(H, W, where)  # before the AO, whose peak memory grows with the pixels
    spec.intrinsics.check_size(H, W, where)
    fg = depth > 0
    if not fg.any():
        raise ValueError(f"{where}: no depth at all (every pixel is 0, negative or not finite: all holes)")
    if spec.normals is None:
        return depth, None
    npath = _normals_path(spec.normals, name, path)
    n = read_normals(npath)
    if n.shape != (H, W, 3):
        raise ValueError(f"normals file {npath}: shape {n.shape}, but its depth map {path} is {W}x{H}: "
                         f"expected ({H}, {W}, 3)")
    n = np.moveaxis(n, -1, 0).astype(np.float32)
    if spec.convention == "opencv":  # OpenCV camera axes (+Y down, +Z forward) -> OpenGL
        n = n * np.array([1, -1, -1], np.float32)[:, None, None]
    length = np.linalg.norm(n, axis=0)
    bad = fg & ~(np.isfinite(length) & (length >= MIN_NORMAL_LENGTH))
    if bad.any():
        raise ValueError(f"normals file {npath}: {int(bad.sum())} pixels with depth have no unit normal "
                         f"(non-finite, or shorter than {MIN_NORMAL_LENGTH})")
    n = np.where(fg, n / np.where(fg, length, 1), 0).astype(np.float32)  # a PNG's are quantised: unit again
    back = _back_facing_share(n, fg, spec.intrinsics)
    if back > MAX_BACK_FACING:
        raise ValueError(f"normals file {npath}: {100 * back:.0f}% of the normals face away from the camera; "
                         f"are they in the other convention than --convention {spec.convention}?")
    return depth, n


def _back_facing_share(n, fg, intr: Intrinsics) -> float:
    """Share of foreground pixels whose normal faces away from the camera (n . ray > 0)."""
    H, W = fg.shape
    x = (np.arange(W) + 0.5 - intr.cx) / intr.fx
    y = -(np.arange(H) + 0.5 - intr.cy) / intr.fy
    dot = n[0] * x[None, :] + n[1] * y[:, None] - n[2]
    return float((dot[fg] > 0).mean())


def _record(path, spec, status, error=None, files=None, timings=None) -> dict:
    return record(spec, {"depth": path, "view": 0}, status, error, files, spec.radius, timings)


def _ao(spec: AoSpec, depth, normals):
    """(AO, normals) of one batch (B, 1, H, W) through the method registry; normals estimated where None."""
    import torch

    from ..geometry import normals_from_depth
    from ..methods.registry import Inputs

    dev = spec.device or "cpu"
    depth = depth.to(dev)
    K = spec.intrinsics.K().to(dev).expand(depth.shape[0], 3, 3)
    with torch.no_grad():
        normals = normals_from_depth(depth, K) if normals is None else normals.to(dev)
    ao = registry_ao(spec, Inputs(depth, normals, K), spec.radius)
    return ao.cpu(), normals.cpu()


class ReadMap(NamedTuple):
    """A depth map read and checked, waiting for its batch."""

    path: str
    name: str
    depth: np.ndarray  # (H, W) float32, holes 0
    normals: np.ndarray | None  # (3, H, W) float32, or None to estimate them
    read_ms: float


class Shaded(NamedTuple):
    """One map's AO (H, W) and normals (3, H, W), or the error the operator raised on it (then both None)."""

    ao: object = None
    normals: object = None
    error: BaseException | None = None


def _shade(spec: AoSpec, maps: list[ReadMap]) -> list[Shaded]:
    """AO of maps of one size, one :class:`Shaded` per map.

    One batch; if it fails, the maps one by one (a map's AO does not depend
    on its batch), so one map the operator refuses fails alone.
    """
    import torch

    depth = torch.from_numpy(np.stack([m.depth for m in maps]))[:, None]
    normals = None if spec.normals is None else torch.from_numpy(np.stack([m.normals for m in maps]))
    try:
        ao, normals = _ao(spec, depth, normals)
        return [Shaded(ao[i, 0], normals[i]) for i in range(len(maps))]
    except (ValueError, RuntimeError, MemoryError) as e:
        if len(maps) == 1:
            return [Shaded(error=e)]
    return [_shade(spec, [m])[0] for m in maps]


def _finish_batch(batch: list[ReadMap], spec, out, manifest, log):
    """AO of a batch of read maps, their files, their records."""
    t0 = time.perf_counter()
    results = _shade(spec, batch)
    ao_ms = (time.perf_counter() - t0) * 1e3 / len(batch)
    log.add_time("ao", time.perf_counter() - t0)
    for m, res in zip(batch, results):
        if res.error is not None:
            rec = _record(m.path, spec, "failed", f"depth map {m.path}: AO failed: {one_line(res.error)}")
        else:
            t1 = time.perf_counter()
            files = map_files(m.name, spec)
            try:
                write_images(out, files, res.ao, res.normals)
                checksums = file_checksums(out, files)  # what a resume verifies
                timings = {"read": round(m.read_ms, 2), "ao": round(ao_ms, 2),
                           "write": round((time.perf_counter() - t1) * 1e3, 2)}
                rec = {**_record(m.path, spec, "ok", files=files, timings=timings), "checksums": checksums}
            except (OSError, ValueError) as e:  # a full disk, a read-only folder, an image the writer refuses
                rec = _record(m.path, spec, "failed", f"depth map {m.path}: writing under {out} failed: {e}")
            log.add_time("write", time.perf_counter() - t1)
        manifest.append(rec)
        log.done(rec)


def _inside(path, folder) -> bool:
    path, folder = os.path.abspath(path), os.path.abspath(folder)
    return os.path.commonpath([path, folder]) == folder


def depth_inputs(inputs, out, spec: AoSpec, shard=(0, 1), pattern: str | None = None) -> list[tuple[str, str]]:
    """(path, name) of the depth maps of ``inputs`` that shard (I, N) does.

    Of a folder or a glob, the files whose name matches ``pattern`` (fnmatch;
    None: every depth suffix but :data:`NOT_DEPTH`); a file named in
    ``inputs`` is taken as given. Files under ``out`` (the AO this command
    wrote, when ``out`` lies inside an input folder) and under ``--normals``
    are no depth maps and are left out.
    """
    skip = [out] + ([spec.normals] if spec.normals else [])
    exclude = NOT_DEPTH if pattern is None else ()
    maps = [(p, n) for p, n in expand_inputs(inputs, set(DEPTH_FORMATS), "depth map", pattern, exclude)
            if not any(_inside(p, s) for s in skip)]
    if not maps:
        raise ValueError(f"no depth maps in {' '.join(map(str, inputs))} outside --out"
                         + (" and --normals" if spec.normals else ""))
    return select_shard(maps, shard)


def ao_depth_maps(inputs, out, spec: AoSpec, *, shard=(0, 1), pattern: str | None = None,
                  progress: bool = True) -> dict:
    """AO for every depth map in ``inputs`` into ``out`` (see the module doc and docs/datasets.md).

    Args:
        inputs: depth map files (``.png``, ``.exr``, ``.npy``), folders (recursive) and globs.
        out: the output folder; the manifest and ``run.json`` live there.
        spec: what to compute (:class:`AoSpec`).
        shard: (I, N): this run does maps I, I + N, ... of the sorted list.
        pattern: of folders and globs, only the files whose name matches it
            (fnmatch); None: all but :data:`NOT_DEPTH`, the AO and normals a
            bake or an earlier run wrote. Files named in ``inputs`` are taken as given.
        progress: a progress bar on stderr.

    Returns:
        The summary: ``ok``, ``failed``, ``skipped`` (already done), ``seconds``,
        ``views_per_s`` and ``stages_s`` (seconds reading, in AO, writing).
    """
    out = os.fspath(out)
    maps = depth_inputs(inputs, out, spec, shard, pattern)  # bad arguments fail here, before anything is written
    check_run_settings(out, spec.settings())
    sweep_temporaries(out)
    manifest = Manifest(out)
    records = manifest.records()
    todo = [(p, n) for p, n in maps if not manifest.is_done(records.get((p, 0)), map_files(n, spec))]
    log = RunLog("ao", len(todo), len(maps) - len(todo), progress, unit="map")
    from ..checks import size_limit
    from ..constants import MAX_PIXELS, MAX_PIXELS_ENV

    most = size_limit(MAX_PIXELS, MAX_PIXELS_ENV)  # pixels of one batch: its peak memory grows with them
    by_size = {}  # (H, W) -> read maps waiting for a full batch
    for path, name in todo:
        t0 = time.perf_counter()
        try:
            depth, normals = read_map(path, name, spec)
        except (ValueError, FileNotFoundError, OSError) as e:
            rec = _record(path, spec, "failed", one_line(e))
            manifest.append(rec)
            log.done(rec)
            continue
        finally:
            log.add_time("read", time.perf_counter() - t0)
        group = by_size.setdefault(depth.shape, [])
        group.append(ReadMap(path, name, depth, normals, (time.perf_counter() - t0) * 1e3))
        if len(group) == spec.batch or (len(group) + 1) * depth.size > most:
            _finish_batch(by_size.pop(depth.shape), spec, out, manifest, log)
    for group in by_size.values():
        _finish_batch(group, spec, out, manifest, log)
    return log.finish()


def spec_from_args(args) -> AoSpec:
    """An :class:`AoSpec` from ``vsao ao``'s parsed arguments."""
    intrinsics, convention = intrinsics_from_args(args)
    return AoSpec(radius=parse_ao_radius(args.radius), intrinsics=intrinsics, convention=convention,
                  method=args.method, preset=args.preset,
                  formats=parse_formats(args.formats),
                  depth_scale=args.depth_scale, normals=args.normals, write_normals=args.write_normals,
                  device=args.device, batch=args.batch)
