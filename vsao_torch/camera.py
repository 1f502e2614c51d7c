"""Pinhole cameras: camera.json files, intrinsics matrices and pixel rays.

Conventions (docs/conventions.md, shipped as ``vsao_torch/CONVENTIONS.md``):
OpenGL camera axes (+X right, +Y up, looking down -Z); pixel (i, j) has its
centre at ``u = j + 0.5, v = i + 0.5`` and the camera-space ray
``d = ((u - cx) / fx, -(v - cy) / fy, -1)``.
"""
from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass, field

import numpy as np
import torch

from .errors import one_line
from .io import atomic_write_text, read_text

__all__ = ["Camera", "camera_from_dict", "load_camera", "save_camera", "look_at", "pixel_rays", "world_rays",
           "RIGID_TOLERANCE"]

_KEYS = ("width", "height", "fx", "fy", "cx", "cy", "znear", "zfar", "cam_to_world")


@dataclass
class Camera:
    """A pinhole camera with an OpenGL-axes pose (``cam_to_world``, 4x4)."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    znear: float = 0.05
    zfar: float = 100.0
    cam_to_world: np.ndarray = field(default_factory=lambda: np.eye(4))

    def __post_init__(self):
        self.cam_to_world = np.asarray(self.cam_to_world, dtype=np.float64)
        _check_camera(self, "Camera")

    @classmethod
    def from_fov(cls, width, height, fov_y_deg=60.0, cam_to_world=None, znear=0.05, zfar=100.0):
        """A camera with square pixels, a vertical field of view and the principal point centred."""
        f = 0.5 * height / math.tan(math.radians(fov_y_deg) / 2)
        return cls(width, height, f, f, width / 2, height / 2, znear, zfar,
                   np.eye(4) if cam_to_world is None else cam_to_world)

    @property
    def K(self) -> torch.Tensor:
        """(3, 3) float32 intrinsics."""
        return torch.tensor([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]],
                            dtype=torch.float32)

    def to_dict(self) -> dict:
        d = {k: getattr(self, k) for k in _KEYS[:-1]}
        d["cam_to_world"] = self.cam_to_world.tolist()
        return d


#: A ``cam_to_world`` is rigid when its rotation part R has max ``|R^T R - I|`` at most this, det R > 0 and
#: its last row is (0, 0, 0, 1) (to this too): a pose printed with 5 significant digits passes, a
#: scale or shear of 2e-4 and more does not (the renderer would draw it; depth and normals would be wrong).
RIGID_TOLERANCE = 1e-4


def _is_number(v) -> bool:
    """A real number, not a bool (``True`` is an int to Python and JSON readers, never a camera value)."""
    return isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, (bool, np.bool_))


def _shown(v) -> str:
    """A value in a message, cut short (a JSON integer may have any number of digits)."""
    r = repr(v)
    return r if len(r) <= 40 else r[:37] + "..."


def _finite(v) -> bool:
    """A finite real number: anything ``float()`` takes (a numpy or torch scalar) but a bool or a string."""
    if isinstance(v, (bool, np.bool_, str, bytes)):
        return False
    try:
        return math.isfinite(float(v))
    except (OverflowError, TypeError, ValueError):  # OverflowError: an integer past float's range (JSON's has none)
        return False


def _check_camera(cam: Camera, where: str) -> None:
    for k in ("width", "height"):
        v = getattr(cam, k)
        if not _finite(v) or int(v) != v or v < 1:
            raise ValueError(f"{where}: '{k}' must be a positive integer, got {_shown(v)}")
        setattr(cam, k, int(v))
    for k in ("fx", "fy", "cx", "cy", "znear", "zfar"):
        v = getattr(cam, k)
        if not _finite(v):
            raise ValueError(f"{where}: '{k}' must be a finite number, got {_shown(v)}")
        setattr(cam, k, float(v))
    for k in ("fx", "fy"):
        if getattr(cam, k) <= 0:
            raise ValueError(f"{where}: '{k}' must be a positive focal length in pixels, got {_shown(getattr(cam, k))}")
    if not (0 < cam.znear < cam.zfar):
        raise ValueError(f"{where}: expected 0 < 'znear' < 'zfar', got znear={cam.znear}, zfar={cam.zfar}")
    m = cam.cam_to_world
    if m.shape != (4, 4) or not np.all(np.isfinite(m)):
        raise ValueError(f"{where}: 'cam_to_world' must be a finite 4x4 matrix, got shape {m.shape}")
    r = m[:3, :3]
    off = float(np.abs(r.T @ r - np.eye(3)).max())
    if np.abs(m[3] - [0, 0, 0, 1]).max() > RIGID_TOLERANCE or off > RIGID_TOLERANCE or np.linalg.det(r) <= 0:
        raise ValueError(f"{where}: 'cam_to_world' must be a rigid pose: a rotation (R^T R = I within "
                         f"{RIGID_TOLERANCE:g}, det +1; got max |R^T R - I| = {off:.3g}, det {np.linalg.det(r):.3g}), "
                         f"a translation and last row [0, 0, 0, 1] (got {m[3].tolist()})")


def _json_types(d: dict, where: str) -> None:
    """A camera.json object's values of the types the conventions give: integers for the size
    (JSON ``true`` or ``32.0`` is no width), numbers elsewhere, a 4x4 list of numbers for the pose."""
    for k in ("width", "height"):
        if not isinstance(d[k], int) or isinstance(d[k], bool):
            raise ValueError(f"{where}: '{k}' must be a positive integer, got {_shown(d[k])}")
    for k in ("fx", "fy", "cx", "cy", "znear", "zfar"):
        if not _is_number(d[k]):
            raise ValueError(f"{where}: '{k}' must be a number, got {_shown(d[k])}")
    m = d["cam_to_world"]
    if not (isinstance(m, list) and len(m) == 4 and all(
            isinstance(row, list) and len(row) == 4 and all(_is_number(x) for x in row) for row in m)):
        raise ValueError(f"{where}: 'cam_to_world' must be a 4x4 list of numbers (rows), got {json.dumps(m)[:120]}")


def camera_from_dict(d, where: str = "camera") -> Camera:
    """A :class:`Camera` from a camera.json object; errors start with ``where`` and name the key.

    The values must have the conventions' JSON types (:func:`_json_types`); a
    ``cam_to_world`` given as an array (a Camera's own ``to_dict`` turned back) is taken as it is.
    """
    if not isinstance(d, dict):
        raise ValueError(f"{where}: expected a JSON object with keys {', '.join(_KEYS)}")
    missing = [k for k in _KEYS if k not in d]
    if missing:
        raise ValueError(f"{where}: missing key(s) {', '.join(missing)}")
    if isinstance(d["cam_to_world"], np.ndarray):
        d = {**d, "cam_to_world": d["cam_to_world"].tolist()}
    _json_types(d, where)
    try:
        return Camera(**{k: d[k] for k in _KEYS[:-1]}, cam_to_world=np.asarray(d["cam_to_world"], float))
    except ValueError as e:
        raise ValueError(f"{where}: {str(e).removeprefix('Camera: ')}") from None


#: What a camera file holds, for the errors that name it.
CAMERA_FILE = "a camera.json object (see docs/conventions.md)"


def load_camera(path: str | os.PathLike) -> Camera:
    """Read a camera.json (see docs/conventions.md). Errors name the file and the key."""
    path = os.fspath(path)
    where = f"camera file {path}"
    text = read_text(path, where, CAMERA_FILE)
    try:
        d = json.loads(text)
    except (ValueError, RecursionError) as e:
        raise ValueError(f"{where} is not readable JSON ({one_line(e)}); expected {CAMERA_FILE}") from None
    return camera_from_dict(d, where)


def save_camera(camera: Camera, path: str | os.PathLike) -> None:
    atomic_write_text(path, json.dumps(camera.to_dict(), indent=1))


def look_at(eye, target, up=(0.0, 1.0, 0.0)) -> np.ndarray:
    """A 4x4 OpenGL cam_to_world pose at ``eye`` looking at ``target``."""
    eye, target, up = (np.asarray(v, dtype=np.float64) for v in (eye, target, up))
    back = eye - target
    back /= np.linalg.norm(back)
    right = np.cross(up, back)
    if np.linalg.norm(right) < 1e-9:  # looking along `up`: pick any perpendicular
        right = np.cross([1.0, 0.0, 0.0] if abs(back[0]) < 0.9 else [0.0, 0.0, 1.0], back)
    right /= np.linalg.norm(right)
    pose = np.eye(4)
    pose[:3, 0], pose[:3, 1], pose[:3, 2], pose[:3, 3] = right, np.cross(back, right), back, eye
    return pose


def pixel_rays(K: torch.Tensor, height: int, width: int) -> torch.Tensor:
    """Camera-space ray directions ``d`` with ``d.z = -1``, one per pixel centre.

    Args:
        K: (B, 3, 3) or (3, 3) intrinsics.
    Returns:
        (B, 3, H, W) tensor; a pixel's view-space position is ``depth * d``.
    """
    K = K if K.dim() == 3 else K.unsqueeze(0)
    dt = K.dtype if K.dtype.is_floating_point and K.dtype != torch.float16 and K.dtype != torch.bfloat16 else torch.float32
    K = K.to(dt)
    u = torch.arange(width, device=K.device, dtype=dt) + 0.5
    v = torch.arange(height, device=K.device, dtype=dt) + 0.5
    fx, fy, cx, cy = (K[:, 0, 0], K[:, 1, 1], K[:, 0, 2], K[:, 1, 2])
    x = (u[None, None, :] - cx[:, None, None]) / fx[:, None, None]
    y = -(v[None, :, None] - cy[:, None, None]) / fy[:, None, None]
    x, y = torch.broadcast_tensors(x, y)
    return torch.stack([x, y, -torch.ones_like(x)], dim=1)


def world_rays(camera: Camera):
    """World-space rays through every pixel centre, for ray tracing.

    Returns (origin (3,), directions (H * W, 3)) as float64 numpy, row-major
    pixels; directions are not unit: their camera-space z is -1, so a hit at
    ray parameter t lies at view depth t. The values of :func:`pixel_rays`
    (float32 intrinsics widened), computed in numpy (a torch call per image
    waits for its threads on a busy machine).
    """
    K = camera.K.double().numpy()
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    H, W = camera.height, camera.width
    u = np.arange(W, dtype=np.float64) + 0.5
    v = np.arange(H, dtype=np.float64) + 0.5
    d_cam = np.empty((3, H, W))  # the memory layout pixel_rays(...).permute(1, 2, 0) hands the matmul
    d_cam[0] = ((u - cx) / fx)[None, :]
    d_cam[1] = (-(v - cy) / fy)[:, None]
    d_cam[2] = -1.0
    return camera.cam_to_world[:3, 3], d_cam.reshape(3, -1).T @ camera.cam_to_world[:3, :3].T
