"""Pinhole cameras: camera.json files, intrinsics matrices and pixel rays.

Conventions (``shared/CONVENTIONS.md``): OpenGL camera axes (+X right, +Y up,
looking down -Z); pixel (i, j) has its centre at ``u = j + 0.5, v = i + 0.5``
and the camera-space ray ``d = ((u - cx) / fx, -(v - cy) / fy, -1)``.
"""
from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass, field

import numpy as np
import torch

from .io import atomic_write_text

__all__ = ["Camera", "camera_from_dict", "load_camera", "save_camera", "look_at", "pixel_rays", "world_rays"]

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


def _check_camera(cam: Camera, where: str) -> None:
    for k in ("width", "height"):
        v = getattr(cam, k)
        if int(v) != v or v < 1:
            raise ValueError(f"{where}: '{k}' must be a positive integer, got {v!r}")
        setattr(cam, k, int(v))
    for k in ("fx", "fy"):
        v = float(getattr(cam, k))
        if not math.isfinite(v) or v <= 0:
            raise ValueError(f"{where}: '{k}' must be a positive focal length in pixels, got {v!r}")
    for k in ("cx", "cy"):
        if not math.isfinite(float(getattr(cam, k))):
            raise ValueError(f"{where}: '{k}' must be finite, got {getattr(cam, k)!r}")
    if not (0 < cam.znear < cam.zfar):
        raise ValueError(f"{where}: expected 0 < 'znear' < 'zfar', got znear={cam.znear}, zfar={cam.zfar}")
    m = cam.cam_to_world
    if m.shape != (4, 4) or not np.all(np.isfinite(m)):
        raise ValueError(f"{where}: 'cam_to_world' must be a finite 4x4 matrix, got shape {m.shape}")
    if not np.allclose(m[3], [0, 0, 0, 1]) or abs(np.linalg.det(m[:3, :3])) < 1e-9:
        raise ValueError(f"{where}: 'cam_to_world' must be an invertible rigid pose with last row [0, 0, 0, 1]")


def camera_from_dict(d, where: str = "camera") -> Camera:
    """A :class:`Camera` from a camera.json object; errors start with ``where`` and name the key."""
    if not isinstance(d, dict):
        raise ValueError(f"{where}: expected a JSON object with keys {', '.join(_KEYS)}")
    missing = [k for k in _KEYS if k not in d]
    if missing:
        raise ValueError(f"{where}: missing key(s) {', '.join(missing)}")
    try:
        return Camera(**{k: d[k] for k in _KEYS[:-1]}, cam_to_world=np.asarray(d["cam_to_world"], float))
    except ValueError as e:
        raise ValueError(f"{where}: {str(e).removeprefix('Camera: ')}") from None
    except TypeError as e:
        raise ValueError(f"{where}: bad value type ({e})") from None


def load_camera(path: str | os.PathLike) -> Camera:
    """Read a camera.json (see the conventions). Errors name the file and the key."""
    path = os.fspath(path)
    try:
        with open(path) as f:
            d = json.load(f)
    except FileNotFoundError:
        raise FileNotFoundError(f"camera file not found: {path}") from None
    except (OSError, json.JSONDecodeError) as e:
        raise ValueError(f"camera file {path} is not readable JSON: {e}") from None
    return camera_from_dict(d, f"camera file {path}")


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
