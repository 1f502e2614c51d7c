"""Image files per the conventions: AO, depth and normals as PNG, NPY or EXR.

Every writer writes to a temporary name in the target folder and renames it,
so an interrupted run never leaves a half-written file under the final name.
The readers take what the writers write and the forms other tools commonly
write (8-bit PNGs, EXR depth under ``Z``); for anything else they raise
FileNotFoundError or ValueError naming the file and what was expected.
"""
from __future__ import annotations

import math
import os
import tempfile
from contextlib import contextmanager

import numpy as np

from .errors import one_line

__all__ = ["write_ao", "read_ao", "write_depth", "read_depth", "write_normals", "read_normals", "atomic_path",
           "atomic_write_text", "read_text", "AO_FORMATS", "DEPTH_FORMATS", "NORMALS_FORMATS", "PNG_DEPTH_SCALE"]

AO_FORMATS = (".png", ".npy", ".exr")
DEPTH_FORMATS = (".npy", ".exr", ".png")
NORMALS_FORMATS = (".npy", ".png")
# Depth PNGs hold millimetres (write_depth; RGB-D datasets do the same): value / 1000 = metres
PNG_DEPTH_SCALE = 1000.0
# Largest code of a grayscale PNG by Pillow mode. "I" is how some Pillow
# versions open 16-bit grayscale; PNG has no deeper grayscale.
_PNG_GRAY_FULL_SCALE = {"L": 255, "I;16": 65535, "I;16B": 65535, "I;16L": 65535, "I": 65535}
# EXR channels a single-channel image is found under, in this order when a file
# has several: ours ("Y"), the EXR depth channel ("Z", "layer.Z" in multi-layer files)
_EXR_AO_NAMES = ("Y",)
_EXR_DEPTH_NAMES = ("Y", "Z", "depth")


def temp_prefix(host: str | None = None, pid: int | None = None) -> str:
    """``.tmp-<host>-<pid>-``: how :func:`atomic_path` starts its temporary names."""
    import socket

    host = socket.gethostname() if host is None else host
    return f".tmp-{host.replace('-', '_')}-{os.getpid() if pid is None else pid}-"


@contextmanager
def atomic_path(path):
    """Yield a temporary path beside ``path`` (same suffix); rename onto ``path`` on success."""
    path = os.fspath(path)
    folder = os.path.dirname(os.path.abspath(path))
    os.makedirs(folder, exist_ok=True)
    tmp = None
    try:
        # host and pid in the name let a later run tell a dead writer's leftovers from a live one's
        fd, tmp = tempfile.mkstemp(dir=folder, prefix=temp_prefix(), suffix=os.path.splitext(path)[1])
        os.close(fd)
        yield tmp
        # mkstemp makes the file 0600; give it the mode a plain open() would
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)
        os.replace(tmp, path)
    except OSError as e:
        # a full disk or a read-only folder names the file being written, not its temporary name
        # (a failed write() names none)
        if e.errno is not None and (e.filename is None or os.path.basename(os.fspath(e.filename)).startswith(".tmp-")):
            raise OSError(e.errno, e.strerror, path) from e  # OSError picks the subclass by errno
        raise
    finally:
        if tmp is not None and os.path.exists(tmp):
            os.unlink(tmp)


def read_text(path, where: str, expected: str) -> str:
    """A small text input (a camera or intrinsics file) as a string; a file that is not there raises
    FileNotFoundError, a folder, an unreadable or a binary file ValueError, each naming ``where`` and
    saying what was ``expected``."""
    try:
        with open(path, "rb") as f:
            data = f.read()
    except FileNotFoundError:
        raise FileNotFoundError(f"{where}: file not found") from None
    except OSError as e:
        raise ValueError(f"{where}: not readable ({e.strerror or one_line(e)}); expected {expected}") from None
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as e:
        raise ValueError(f"{where}: not a text file (byte {e.start} is not UTF-8); expected {expected}") from None


def atomic_write_text(path, text: str) -> None:
    with atomic_path(path) as tmp, open(tmp, "w") as f:
        f.write(text)


def _to_numpy_2d(x, name):
    import torch

    if isinstance(x, torch.Tensor):
        x = x.detach().float().cpu().numpy()
    x = np.asarray(x, dtype=np.float32)
    # only leading axes of size 1 go (B, C of (1, 1, H, W)): a 1 x 1 or 1 x N image is an image (np.squeeze
    # made a 1 x 64 map one-dimensional and a 1 x 1 view a scalar, and the run stopped; issue 21)
    while x.ndim > 2 and x.shape[0] == 1:
        x = x[0]
    if x.ndim != 2:
        raise ValueError(f"{name}: expected one image of shape (H, W) (or (1, 1, H, W)), got shape {x.shape}")
    return x


def _suffix(path, allowed):
    ext = os.path.splitext(os.fspath(path))[1].lower()
    if ext not in allowed:
        raise ValueError(f"output file {path}: unsupported extension {ext or '(none)'}; expected one of {', '.join(allowed)}")
    return ext


def _write_exr(path, arr):
    import OpenEXR

    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    OpenEXR.File(header, {"Y": np.ascontiguousarray(arr, dtype=np.float32)}).write(path)


def _write_png16(path, arr):
    from PIL import Image

    Image.fromarray(np.ascontiguousarray(arr, dtype=np.uint16)).save(path, format="PNG")


def _write_png16_rgb(path, rgb):
    """(H, W, 3) uint16 as a 16-bit RGB PNG (Pillow cannot write one; pypng can).

    PNG stores 16-bit samples big-endian; pypng's ``write_packed`` takes rows
    already in that byte order, so no Python loop runs per sample. Every row
    gets PNG filter 0 and zlib's default level: the same input gives the same bytes.
    """
    import png

    h, w, _ = rgb.shape
    rows = np.ascontiguousarray(rgb, dtype=">u2").reshape(h, w * 3).view(np.uint8)
    with open(path, "wb") as f:
        png.Writer(w, h, greyscale=False, alpha=False, bitdepth=16).write_packed(f, rows)


def _input(path, what: str, allowed) -> tuple[str, str]:
    """(path, lower-case extension) of an existing input file with a known extension."""
    path = os.fspath(path)
    ext = os.path.splitext(path)[1].lower()
    if ext not in allowed:
        raise ValueError(f"{what} file {path}: unsupported extension {ext or '(none)'}; "
                         f"expected one of {', '.join(allowed)}")
    if not os.path.isfile(path):
        raise FileNotFoundError(f"{what} file {path}: no such file")
    return path, ext


def _decode(path, what: str, fmt: str, load):
    """``load(path)``, with any failure of the format's library (a corrupt or
    truncated file, another format under this extension) as one ValueError."""
    try:
        return load(path)
    except Exception as e:
        raise ValueError(f"{what} file {path}: not a readable {fmt} file ({one_line(e, typed=True)})") from e


def _load_npy(path):
    return np.load(path, allow_pickle=False)


def _load_exr(path):
    import OpenEXR

    with OpenEXR.File(path) as f:
        return {name: np.array(c.pixels) for name, c in f.channels().items()}


def _load_png_gray(path):
    """(Pillow mode, band count, pixels) of a PNG; Pillow decodes in C, whatever filters the writer chose."""
    from PIL import Image

    with Image.open(path) as im:
        if im.format != "PNG":
            raise ValueError(f"the file holds a {im.format} image")
        return im.mode, len(im.getbands()), np.asarray(im)


def _load_png_rgb(path):
    """(info, (H, W * planes) pixels) of a PNG through pypng (Pillow reads 16-bit RGB as 8-bit)."""
    import png

    _, h, rows, info = png.Reader(filename=path).read()
    dtype = np.uint16 if info["bitdepth"] > 8 else np.uint8  # pypng's rows: array('H') or bytearray
    return info, np.stack([np.frombuffer(r, dtype) for r in rows])


def _real(a, path, what):
    if a.dtype.kind not in "iuf":
        raise ValueError(f"{what} file {path}: expected a real numeric array, got dtype {a.dtype}")
    return a


def _exr_channel(channels: dict, path, what: str, names) -> np.ndarray:
    """The only channel, or else the one named by the first of ``names`` that names exactly one."""
    if len(channels) == 1:
        (name, a), = channels.items()
        if a.ndim == 3:  # OpenEXR groups R, G, B (and A) into one channel "RGB(A)"
            raise ValueError(f"{what} file {path}: its only channel, {name}, holds {a.shape[-1]} values a pixel; "
                             "expected a single-channel image")
        return a
    for want in names:
        hits = sorted(k for k in channels if k.rsplit(".", 1)[-1].lower() == want.lower())
        if len(hits) == 1:
            return channels[hits[0]]
        if len(hits) > 1:
            raise ValueError(f"{what} file {path}: several channels could be the {what}: {', '.join(hits)}")
    raise ValueError(f"{what} file {path}: {len(channels)} channels ({', '.join(sorted(channels))}) and none "
                     f"named {' or '.join(names)}; expected a single channel or one of those")


def _read_single_channel(path, what: str, allowed, exr_names):
    """One single-channel image: (values (H, W), full scale), the full scale being
    the PNG's largest code (255 or 65535) and None for the float formats."""
    path, ext = _input(path, what, allowed)
    if ext == ".png":
        mode, bands, a = _decode(path, what, "PNG", _load_png_gray)
        if mode not in _PNG_GRAY_FULL_SCALE:
            raise ValueError(f"{what} file {path}: expected a single-channel (grayscale) 8- or 16-bit PNG, "
                             f"got mode {mode} with {bands} channel(s)")
        return a, _PNG_GRAY_FULL_SCALE[mode]
    if ext == ".npy":
        a = _real(_decode(path, what, "NPY", _load_npy), path, what)
    else:
        a = _real(_exr_channel(_decode(path, what, "OpenEXR", _load_exr), path, what, exr_names), path, what)
    if a.ndim != 2:
        raise ValueError(f"{what} file {path}: expected one single-channel image of shape (H, W), got shape {a.shape}")
    return a, None


def write_ao(path, ao) -> None:
    """Write one AO image: 16-bit PNG (round(ao * 65535)), ``.npy`` float32 or ``.exr`` float32."""
    ext = _suffix(path, AO_FORMATS)
    ao = _to_numpy_2d(ao, "ao")
    with atomic_path(path) as tmp:
        if ext == ".png":
            _write_png16(tmp, np.round(np.clip(ao, 0, 1) * 65535))
        elif ext == ".npy":
            np.save(tmp, ao)
        else:
            _write_exr(tmp, ao)


def read_ao(path) -> np.ndarray:
    """Read an AO image as :func:`write_ao` writes it.

    Args:
        path: ``.png`` (16-bit, or 8-bit: code / 255), ``.npy`` or ``.exr``
            (channel ``Y``, or its only channel).

    Returns:
        float32 array, shape (H, W); a PNG's values are in [0, 1].
    """
    a, full = _read_single_channel(path, "AO", AO_FORMATS, _EXR_AO_NAMES)
    return (a / full if full else a).astype(np.float32)


def write_depth(path, depth, png_mm: bool = False) -> None:
    """Depth as ``.npy``/``.exr`` float32 (background 0), or a 16-bit PNG in millimetres."""
    ext = _suffix(path, (".npy", ".exr", ".png"))
    d = _to_numpy_2d(depth, "depth")
    d = np.where(np.isfinite(d) & (d > 0), d, 0).astype(np.float32)
    with atomic_path(path) as tmp:
        if ext == ".npy":
            np.save(tmp, d)
        elif ext == ".exr":
            _write_exr(tmp, d)
        else:
            _write_png16(tmp, np.clip(np.round(d * PNG_DEPTH_SCALE), 0, 65535))


def read_depth(path, depth_scale: float | None = None) -> np.ndarray:
    """Read a depth map: ours (:func:`write_depth`) or an RGB-D dataset's.

    Args:
        path: ``.npy`` (H, W) array, ``.exr`` (channel ``Y``, ``Z`` or
            ``depth``, or the only channel) or grayscale 16- or 8-bit ``.png``.
        depth_scale: stored value / ``depth_scale`` = depth in scene units.
            Default: :data:`PNG_DEPTH_SCALE` (millimetres) for PNG, 1 otherwise.

    Returns:
        float32 array, shape (H, W), of view-space depth; 0 where the file
        holds 0, a negative or a non-finite value (background, sensor holes).
    """
    if depth_scale is not None and (isinstance(depth_scale, bool) or not isinstance(depth_scale, (int, float))
                                    or not math.isfinite(depth_scale) or depth_scale <= 0):
        raise ValueError(f"read_depth: `depth_scale` must be a positive finite number (stored value / "
                         f"depth_scale = depth), got {depth_scale!r}")
    a, full = _read_single_channel(path, "depth", DEPTH_FORMATS, _EXR_DEPTH_NAMES)
    scale = depth_scale if depth_scale is not None else (PNG_DEPTH_SCALE if full else 1.0)
    d = a.astype(np.float64) / scale  # float64, then one rounding to float32: x / 1 stays exact
    valid = np.isfinite(d) & (d > 0)
    top = float(d[valid].max()) if valid.any() else 0.0
    if top > np.finfo(np.float32).max:  # would round to inf: a wrong scale, not a hole
        raise ValueError(f"depth map {os.fspath(path)}: a stored value / depth_scale {scale:g} is {top:.3g}, past "
                         f"float32's {np.finfo(np.float32).max:.3g}: expected a depth_scale giving scene units "
                         "(stored value / depth_scale = depth)")
    return np.where(valid, d, 0).astype(np.float32)


def write_normals(path, normals) -> None:
    """View-space normals: ``.npy`` float32 (H, W, 3), or a 16-bit RGB PNG of
    round(clip(n * 0.5 + 0.5, 0, 1) * 65535) (non-finite components as 0).

    Args:
        normals: an array (H, W, 3), or (3, H, W) when its last axis is not 3; a tensor (3, H, W) or
            (1, 3, H, W), as a G-buffer holds them.
    """
    import torch

    ext = _suffix(path, NORMALS_FORMATS)
    tensor = isinstance(normals, torch.Tensor)
    n = normals.detach().float().cpu().numpy() if tensor else np.asarray(normals)
    while n.ndim > 3 and n.shape[0] == 1:  # leading axes only: an image 1 pixel high or wide stays 3-D
        n = n[0]
    # a tensor is channels-first, as the conventions batch it (a width of 3 is no channel axis then)
    if n.ndim == 3 and n.shape[0] == 3 and (tensor or n.shape[-1] != 3):
        n = np.moveaxis(n, 0, -1)
    if n.ndim != 3 or n.shape[-1] != 3:
        raise ValueError(f"normals: expected (H, W, 3) or (1, 3, H, W), got shape {n.shape}")
    with atomic_path(path) as tmp:
        if ext == ".npy":
            np.save(tmp, n.astype(np.float32))
        else:
            n = np.where(np.isfinite(n), n, 0).astype(np.float64)
            _write_png16_rgb(tmp, np.round(np.clip(n * 0.5 + 0.5, 0, 1) * 65535).astype(np.uint16))


def read_normals(path) -> np.ndarray:
    """Read view-space normals as :func:`write_normals` writes them.

    Args:
        path: ``.npy`` (H, W, 3) array, or an RGB ``.png``, 16-bit (code / 65535
            * 2 - 1, the writer's inverse) or 8-bit (code / 255 * 2 - 1).

    Returns:
        float32 array, shape (H, W, 3). A PNG's normals are as quantised
        (within 1/65535, or 1/255, of the written ones), not renormalised.
    """
    path, ext = _input(path, "normals", NORMALS_FORMATS)
    if ext == ".npy":
        n = _real(_decode(path, "normals", "NPY", _load_npy), path, "normals")
        if n.ndim != 3 or n.shape[-1] != 3:
            raise ValueError(f"normals file {path}: expected an array of shape (H, W, 3), got shape {n.shape}")
        return n.astype(np.float32)
    info, rows = _decode(path, "normals", "PNG", _load_png_rgb)
    if info["planes"] != 3 or info["bitdepth"] not in (8, 16):
        kind = "palette" if "palette" in info else f"{info['planes']}-channel"
        raise ValueError(f"normals file {path}: expected an 8- or 16-bit RGB PNG, got a {info['bitdepth']}-bit "
                         f"{kind} PNG")
    w, h = info["size"]
    full = (1 << info["bitdepth"]) - 1
    return (rows.reshape(h, w, 3) / full * 2 - 1).astype(np.float32)
