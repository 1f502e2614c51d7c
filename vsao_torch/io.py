"""Image files per the conventions: AO, depth and normals as PNG, NPY or EXR.

Every writer writes to a temporary name in the target folder and renames it,
so an interrupted run never leaves a half-written file under the final name.
"""
from __future__ import annotations

import os
import tempfile
from contextlib import contextmanager

import numpy as np

__all__ = ["write_ao", "read_ao", "write_depth", "write_normals", "atomic_path", "atomic_write_text", "AO_FORMATS"]

AO_FORMATS = (".png", ".npy", ".exr")


@contextmanager
def atomic_path(path):
    """Yield a temporary path beside ``path`` (same suffix); rename onto ``path`` on success."""
    path = os.fspath(path)
    folder = os.path.dirname(os.path.abspath(path))
    os.makedirs(folder, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=folder, prefix=".tmp-", suffix=os.path.splitext(path)[1])
    os.close(fd)
    try:
        yield tmp
        # mkstemp makes the file 0600; give it the mode a plain open() would
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def atomic_write_text(path, text: str) -> None:
    with atomic_path(path) as tmp, open(tmp, "w") as f:
        f.write(text)


def _to_numpy_2d(x, name):
    import torch

    if isinstance(x, torch.Tensor):
        x = x.detach().float().cpu().numpy()
    x = np.asarray(x, dtype=np.float32)
    x = np.squeeze(x)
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
    """Read an AO image written by :func:`write_ao` as float32 (H, W) in [0, 1]."""
    ext = _suffix(path, AO_FORMATS)
    if ext == ".npy":
        return np.load(path).astype(np.float32)
    if ext == ".exr":
        import OpenEXR

        with OpenEXR.File(os.fspath(path)) as f:
            return np.asarray(f.channels()["Y"].pixels, dtype=np.float32)
    from PIL import Image

    return np.asarray(Image.open(path), dtype=np.float32) / 65535.0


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
            _write_png16(tmp, np.clip(np.round(d * 1000), 0, 65535))


def write_normals(path, normals) -> None:
    """View-space normals: ``.npy`` float32 (H, W, 3), or a 16-bit RGB PNG of n * 0.5 + 0.5."""
    import torch

    ext = _suffix(path, (".npy", ".png"))
    n = normals.detach().float().cpu().numpy() if isinstance(normals, torch.Tensor) else np.asarray(normals)
    n = np.squeeze(n)
    if n.ndim == 3 and n.shape[0] == 3 and n.shape[-1] != 3:
        n = np.moveaxis(n, 0, -1)
    if n.ndim != 3 or n.shape[-1] != 3:
        raise ValueError(f"normals: expected (H, W, 3) or (1, 3, H, W), got shape {n.shape}")
    with atomic_path(path) as tmp:
        if ext == ".npy":
            np.save(tmp, n.astype(np.float32))
        else:
            import imageio.v3 as iio

            iio.imwrite(tmp, np.round(np.clip(n * 0.5 + 0.5, 0, 1) * 65535).astype(np.uint16), extension=".png")
