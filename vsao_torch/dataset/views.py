"""Where a dataset's cameras come from: views placed around a mesh's bounds
(a Fibonacci sphere or an orbit), or a camera file; and the AO radius, given
in scene units or as a fraction of each mesh's size.

Placement, for a mesh whose bounding box has centre c and half-diagonal r:
each camera looks at c from distance d = r / sin(fov / 2), so the bounding
sphere fits the narrower field of view; its clip planes hug the sphere
(znear = max(d - 1.05 r, d / 1000), zfar = d + 1.05 r), which keeps the
24-bit depth buffer's precision on the mesh, not on empty space.

- ``sphere``: N directions on a Fibonacci sphere (golden-angle spiral, equal
  area per point), turned by a rotation drawn from ``seed``: the same seed
  gives the same cameras, another seed other ones.
- ``orbit``: N azimuths evenly around ``up`` at a fixed elevation, starting
  at an azimuth drawn from ``seed``.
"""
from __future__ import annotations

import json
import math
import os

import numpy as np

from ..camera import Camera, camera_from_dict, look_at
from ..errors import one_line
from ..io import read_text
from .core import parse_radius, resolve_radius  # noqa: F401 (public here before core.py)

__all__ = ["view_cameras", "fibonacci_directions", "orbit_directions", "load_cameras", "parse_radius", "resolve_radius",
           "VIEW_MODES"]

VIEW_MODES = ("sphere", "orbit")
#: Clip planes sit this much outside the bounding sphere, so the mesh is never clipped.
CLIP_MARGIN = 1.05
#: znear never below the distance over this: the depth buffer's precision falls as far / near grows.
MAX_FAR_OVER_NEAR = 1000.0


def _rotation(seed: int) -> np.ndarray:
    """A uniformly random rotation (QR of a Gaussian matrix, signs fixed), from ``seed``."""
    q, r = np.linalg.qr(np.random.default_rng(seed).standard_normal((3, 3)))
    q *= np.sign(np.diag(r))
    if np.linalg.det(q) < 0:
        q[:, 0] = -q[:, 0]
    return q


def _indices(n: int, views) -> np.ndarray:
    """The view numbers asked for (all ``n`` when ``views`` is None), checked to lie in [0, n)."""
    if n < 1:
        raise ValueError(f"views: expected a positive number of views, got {n}")
    idx = np.arange(n) if views is None else np.asarray(views, np.int64).reshape(-1)
    if idx.size and (idx.min() < 0 or idx.max() >= n):
        raise ValueError(f"views: view numbers must lie in [0, {n}), got {idx.min()}..{idx.max()}")
    return idx


def fibonacci_directions(n: int, seed: int = 0, views=None) -> np.ndarray:
    """(len(views), 3) unit vectors: points ``views`` (default all n) of an n-point Fibonacci sphere
    turned by a seeded random rotation. Point k depends only on (k, n, seed), so a chunk of views
    costs its own size, not n (issue 21: every 16-view chunk placed all 100000 cameras)."""
    k = _indices(n, views) + 0.5
    z = 1.0 - 2.0 * k / n
    phi = k * math.pi * (3.0 - math.sqrt(5.0))  # the golden angle
    s = np.sqrt(1.0 - z * z)
    d = np.stack([s * np.cos(phi), s * np.sin(phi), z], axis=1)
    R = _rotation(seed)
    # d @ R.T written out: a BLAS product may round a row differently with the number of rows (one row
    # takes another path), and a chunk's camera must be bit for bit the one of the whole list
    return d[:, 0:1] * R[:, 0] + d[:, 1:2] * R[:, 1] + d[:, 2:3] * R[:, 2]


def orbit_directions(n: int, elevation_deg: float = 30.0, up=(0.0, 1.0, 0.0), seed: int = 0,
                     views=None) -> np.ndarray:
    """(len(views), 3) unit vectors at ``elevation_deg`` above the plane normal to ``up``, evenly in
    azimuth: views ``views`` (default all n) of n."""
    idx = _indices(n, views)
    up = np.asarray(up, float) / np.linalg.norm(up)
    a = np.cross(up, [1.0, 0.0, 0.0] if abs(up[0]) < 0.9 else [0.0, 0.0, 1.0])
    a /= np.linalg.norm(a)
    b = np.cross(up, a)
    az = np.random.default_rng(seed).uniform(0, 2 * math.pi) + 2 * math.pi * idx / n
    e = math.radians(elevation_deg)
    return (math.cos(e) * (np.cos(az)[:, None] * a + np.sin(az)[:, None] * b) + math.sin(e) * up)


def view_cameras(bounds, n: int, width: int, height: int, *, mode: str = "sphere", fov_deg: float = 50.0,
                 up=(0.0, 1.0, 0.0), elevation_deg: float = 30.0, seed: int = 0, views=None) -> list[Camera]:
    """``n`` cameras looking at the centre of ``bounds`` ((2, 3) min and max corners), framing its bounding sphere.

    ``fov_deg`` is the vertical field of view; ``up`` the world's up axis (pybullet_data meshes are Z-up).
    ``views``: only the cameras of these view numbers (in [0, n)), each the one the full list holds
    there, at a cost linear in their number.
    """
    if mode not in VIEW_MODES:
        raise ValueError(f"view mode must be one of {', '.join(VIEW_MODES)}, got {mode!r}")
    bounds = np.asarray(bounds, float)
    centre = bounds.mean(axis=0)
    r = 0.5 * float(np.linalg.norm(bounds[1] - bounds[0]))
    if not np.isfinite(r) or r <= 0:
        raise ValueError(f"bounds {bounds.tolist()}: expected a box of positive size")
    narrow = math.radians(fov_deg) if height <= width else 2 * math.atan(math.tan(math.radians(fov_deg) / 2) * width / height)
    dist = r / math.sin(narrow / 2)
    dirs = (fibonacci_directions(n, seed, views) if mode == "sphere"
            else orbit_directions(n, elevation_deg, up, seed, views))
    znear = max(dist - CLIP_MARGIN * r, dist / MAX_FAR_OVER_NEAR)
    zfar = dist + CLIP_MARGIN * r
    return [Camera.from_fov(width, height, fov_deg, look_at(centre + dist * d, centre, up), znear=znear, zfar=zfar)
            for d in dirs]


def load_cameras(path) -> list[Camera]:
    """Cameras from a file: a camera.json object, a JSON list of them, or JSONL (one per line).

    Each object has the keys of the conventions' camera.json. Errors name the file and the entry.
    """
    path = os.fspath(path)
    expected = "a camera.json object, a JSON list of them or JSONL (one per line)"
    text = read_text(path, f"--cameras {path}", expected)
    try:
        data = json.loads(text)
        entries = data if isinstance(data, list) else [data]
    except (ValueError, RecursionError):
        try:
            entries = [json.loads(line) for line in text.splitlines() if line.strip()]
        except (ValueError, RecursionError) as e:
            raise ValueError(f"--cameras {path}: neither JSON nor JSONL ({one_line(e)}); expected {expected}") from None
    if not entries:
        raise ValueError(f"--cameras {path}: no cameras in the file")
    cams = [camera_from_dict(e, f"--cameras {path}, camera {i}") for i, e in enumerate(entries)]
    if len({(c.width, c.height) for c in cams}) != 1:
        raise ValueError(f"--cameras {path}: every camera must have the same width and height")
    return cams
