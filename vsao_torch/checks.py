"""Input checks shared by every stage. Each error names the argument, what it
got and what it expects; each check is written once, here."""
from __future__ import annotations

import math

import torch

__all__ = ["FLOATS", "foreground", "check_depth", "check_normals", "check_K", "check_radius", "check_count",
           "check_thickness", "check_bins", "check_window", "check_voxels", "per_image", "check_device"]

FLOATS = (torch.float16, torch.bfloat16, torch.float32, torch.float64)


def check_device(device, name: str = "device") -> torch.device | None:
    """``device`` as a ``torch.device`` (None stays None), refusing a CUDA device this torch cannot reach
    before any work starts (torch says so only at the first tensor moved, as an AssertionError)."""
    if device is None:
        return None
    try:
        dev = torch.device(device)
    except (RuntimeError, TypeError, ValueError):
        raise ValueError(f"`{name}` must be a torch device such as 'cpu', 'cuda' or 'cuda:1', got {device!r}") from None
    if dev.type == "cuda":
        if not torch.cuda.is_available():
            raise ValueError(f"`{name}` {device!r}: no CUDA device is available to this torch "
                             f"({torch.__version__}, torch.cuda.is_available() is False)")
        if dev.index is not None and dev.index >= torch.cuda.device_count():
            raise ValueError(f"`{name}` {device!r}: this machine has {torch.cuda.device_count()} CUDA device(s)")
    return dev


def foreground(depth: torch.Tensor) -> torch.Tensor:
    """Pixels holding geometry, per the conventions: finite and positive depth
    (0, negative, NaN and inf are background)."""
    return torch.isfinite(depth) & (depth > 0)


def check_depth(depth, name: str = "depth") -> None:
    if not isinstance(depth, torch.Tensor):
        raise TypeError(f"`{name}` must be a torch.Tensor of shape (B, 1, H, W), got {type(depth).__name__}")
    if depth.dim() != 4 or depth.shape[1] != 1:
        raise ValueError(f"`{name}` must have shape (B, 1, H, W), got {tuple(depth.shape)}")
    if depth.numel() == 0:
        raise ValueError(f"`{name}` must hold at least one image of at least 1 x 1 pixels, got shape "
                         f"{tuple(depth.shape)}")
    if depth.dtype not in FLOATS:
        raise TypeError(f"`{name}` must be a float tensor (float16/bfloat16/float32/float64), got {depth.dtype}")


def check_normals(normals, depth, name: str = "normals") -> None:
    if not isinstance(normals, torch.Tensor):
        raise TypeError(f"`{name}` must be a torch.Tensor of shape (B, 3, H, W), got {type(normals).__name__}")
    B, _, H, W = depth.shape
    if tuple(normals.shape) != (B, 3, H, W):
        raise ValueError(f"`{name}` must have shape (B, 3, H, W) = {(B, 3, H, W)} to match depth, "
                         f"got {tuple(normals.shape)}")
    if normals.dtype not in FLOATS:
        raise TypeError(f"`{name}` must be a float tensor, got {normals.dtype}")
    if normals.device != depth.device:
        raise ValueError(f"`{name}` is on {normals.device} but depth is on {depth.device}; put both on one device")


def check_K(K, depth, name: str = "K") -> torch.Tensor:
    """Returns K as (B, 3, 3)."""
    if not isinstance(K, torch.Tensor):
        raise TypeError(f"`{name}` must be a torch.Tensor of shape (3, 3) or (B, 3, 3), got {type(K).__name__}")
    B = depth.shape[0]
    if K.shape == (3, 3):
        K = K.expand(B, 3, 3)
    if K.dim() != 3 or K.shape[1:] != (3, 3) or K.shape[0] not in (1, B):
        raise ValueError(f"`{name}` must have shape (3, 3) or (B, 3, 3) with B = {B}, got {tuple(K.shape)}")
    if not K.dtype.is_floating_point:
        raise TypeError(f"`{name}` must be a float tensor, got {K.dtype}")
    if K.device != depth.device:
        raise ValueError(f"`{name}` is on {K.device} but depth is on {depth.device}; put both on one device")
    if K.device.type == "cpu":  # values on an accelerator are not read back (that would wait for it)
        check_K_values(K, name)
    return K.expand(B, 3, 3)


#: Focal lengths a pinhole K may have, in pixels. Below 1e-3 px a pixel spans
#: nearly a hemisphere (every ray leaves the image at once: AO 1 everywhere);
#: above 1e8 px the projection ``fx x / z`` overflows float32 for scene
#: coordinates past ~1e30 and a 1000-pixel image sees 1e-5 degrees.
FOCAL_RANGE = (1e-3, 1e8)


def check_K_values(K: torch.Tensor, name: str = "K") -> None:
    """A pinhole K per the conventions: finite, ``[[fx, 0, cx], [0, fy, cy],
    [0, 0, 1]]`` with fx, fy in :data:`FOCAL_RANGE` and |cx|, |cy| at most its
    top (no skew: the marches project without it, so it would be silently
    ignored)."""
    k = K.detach().double().reshape(-1, 3, 3)
    lo, hi = FOCAL_RANGE
    if not torch.isfinite(k).all():
        raise ValueError(f"`{name}` must be finite, got {K.tolist()}")
    if (k[:, 2] != torch.tensor([0.0, 0.0, 1.0], dtype=k.dtype)).any() or (k[:, 1, 0] != 0).any():
        raise ValueError(f"`{name}` must be a pinhole matrix [[fx, 0, cx], [0, fy, cy], [0, 0, 1]], got {K.tolist()}")
    if (k[:, 0, 1] != 0).any():
        raise ValueError(f"`{name}` has skew K[0, 1] = {k[:, 0, 1].tolist()}: not supported (resample the image "
                         "to a skew-free camera)")
    f = k[:, [0, 1], [0, 1]]
    if ((f < lo) | (f > hi)).any() or (k[:, :2, 2].abs() > hi).any():
        raise ValueError(f"`{name}`: focal lengths must lie in [{lo:g}, {hi:g}] pixels and the principal point "
                         f"within {hi:g} of the origin, got fx, fy = {f.tolist()}, cx, cy = {k[:, :2, 2].tolist()}")


def _is_number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def check_radius(radius, who: str) -> float:
    """A finite, non-negative AO distance in scene units, as a float."""
    if not _is_number(radius) or not math.isfinite(radius) or radius < 0:
        raise ValueError(f"{who} needs `radius`, a non-negative finite AO distance in scene units; got {radius!r}")
    return float(radius)


#: The most rays or steps per ray a VSAO preset may take: 4096 directions
#: after the 16 blurred rotations are 65536 effective ones, far past the
#: Monte Carlo noise of any reference here; past it a call runs for minutes on
#: a small image without a word.
MAX_SAMPLES = 4096


def check_count(value, name: str, unit: str = "", most: int | None = None) -> int:
    """A positive integer (a sample count, or a number of bins with ``unit=" bins"``), at most ``most``."""
    if not isinstance(value, int) or isinstance(value, bool) or value < 1:
        raise ValueError(f"`{name}` must be a positive integer{unit}, got {value!r}")
    if most is not None and value > most:
        raise ValueError(f"`{name}` must be at most {most}{unit}, got {value!r}")
    return value


def check_thickness(thickness, allow_inf: bool = True, name: str = "thickness") -> float:
    """A positive thickness in scene units; ``math.inf`` (solid to the far end) where allowed."""
    if not _is_number(thickness) or math.isnan(thickness) or thickness <= 0 or \
            (math.isinf(thickness) and not allow_inf):
        what = "a positive distance in scene units" + (" or math.inf (solid)" if allow_inf else "")
        raise ValueError(f"`{name}` must be {what}, got {thickness!r}")
    return float(thickness)


def check_bins(bins) -> int:
    if not isinstance(bins, int) or isinstance(bins, bool) or bins < 32 or bins % 32:
        raise ValueError(f"`bins` must be a positive multiple of 32 (32, 64, 128, ...), got {bins!r}")
    return bins


def check_window(window) -> tuple:
    ok = (isinstance(window, (tuple, list)) and len(window) == 2
          and all(isinstance(w, int) and w >= 1 and w % 2 == 1 for w in window))
    if not ok:
        raise ValueError(f"`window` must be (pixels, bins), two odd positive integers, e.g. (7, 33); got {window!r}")
    return tuple(window)


def check_voxels(voxels, depth, near, far) -> int:
    """Voxels matching ``depth`` (int32 (B, NW, H, W), same device) and the
    ``near`` and ``far`` they were made with (a fitted range would not be
    theirs); returns the bin count."""
    if near is None or far is None:
        raise ValueError("`voxels` given: pass the `near` and `far` they were made with")
    B, _, H, W = depth.shape
    if not isinstance(voxels, torch.Tensor) or voxels.dtype != torch.int32 or voxels.dim() != 4 \
            or voxels.shape[0] != B or voxels.shape[2:] != (H, W):
        got = f"{voxels.dtype} {tuple(voxels.shape)}" if isinstance(voxels, torch.Tensor) else type(voxels).__name__
        raise ValueError(f"`voxels` must be int32 of shape (B, NW, H, W) = ({B}, NW, {H}, {W}), got {got}")
    if voxels.device != depth.device:
        raise ValueError(f"`voxels` is on {voxels.device} but depth is on {depth.device}")
    return voxels.shape[1] * 32


def per_image(value, B: int, device, name: str) -> torch.Tensor:
    """A number or one value per image -> finite float64 (B,). Values on the
    host (numbers, CPU tensors) are checked to be finite; values already on
    an accelerator are not read back (that would wait for the device)."""
    on_host = not isinstance(value, torch.Tensor) or value.device.type == "cpu"
    t = torch.as_tensor(value, dtype=torch.float64, device=device).reshape(-1)
    if t.numel() not in (1, B):
        raise ValueError(f"`{name}` must be a number or have one value per image (B = {B}), got {t.numel()} values")
    if on_host and not torch.isfinite(t).all():
        raise ValueError(f"`{name}` must be finite, got {t.tolist()}")
    return t.expand(B).contiguous()


# ---- the dataset tools' bounds (issue 21): one line per input past them, the others go on ----------

def size_limit(default: int, env: str) -> int:
    """``default``, or the positive integer in the environment variable ``env`` (a machine with the memory)."""
    import os

    text = os.environ.get(env)
    if not text:
        return default
    try:
        value = int(text)
    except ValueError:
        value = 0
    if value < 1:
        raise ValueError(f"environment variable {env}={text!r}: expected a positive integer")
    return value


def check_pixels(height: int, width: int, where: str) -> None:
    """Refuse an image of more than :data:`~vsao_torch.constants.MAX_PIXELS` pixels (peak memory grows
    with them), naming ``where`` and the variable that raises the limit."""
    from .constants import MAX_PIXELS, MAX_PIXELS_ENV

    most = size_limit(MAX_PIXELS, MAX_PIXELS_ENV)
    if height * width > most:
        raise ValueError(f"{where}: {width}x{height} = {height * width} pixels, more than the {most} an image may "
                         f"have (peak memory grows with the pixels; set {MAX_PIXELS_ENV} to raise the limit)")


def check_triangles(count: int, where: str) -> None:
    """Refuse a mesh of more than :data:`~vsao_torch.constants.MAX_TRIANGLES` triangles."""
    from .constants import MAX_TRIANGLES, MAX_TRIANGLES_ENV

    most = size_limit(MAX_TRIANGLES, MAX_TRIANGLES_ENV)
    if count > most:
        raise ValueError(f"{where}: {count} triangles, more than the {most} a mesh may have (peak memory grows "
                         f"with the triangles; set {MAX_TRIANGLES_ENV} to raise the limit, or decimate the mesh)")


def check_coordinates(bounds, where: str) -> None:
    """Refuse geometry whose ``bounds`` ((2, 3) corners) reach past
    :data:`~vsao_torch.constants.MAX_COORDINATE` from the origin (or are not finite)."""
    import numpy as np

    from .constants import MAX_COORDINATE

    far = float(np.abs(np.asarray(bounds, np.float64)).max())
    if not far <= MAX_COORDINATE:
        raise ValueError(f"{where}: a vertex lies {far:.3g} from the origin, past the {MAX_COORDINATE:g} scene units a "
                         "mesh may reach (the mesh loader's vertex merge overflows past 9.2e10; move or scale the "
                         "mesh to other units)")


__all__ += ["size_limit", "check_pixels", "check_triangles", "check_coordinates"]
