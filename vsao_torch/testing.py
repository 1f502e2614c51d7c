"""Slow, readable oracles for testing the fast paths (as ``torch.testing``
ships helpers for tests): every accelerated or packed computation of the
package is checked against one of these.

- :func:`dense_voxels`: bins a pixel fills, by plain comparison (for the packers).
- :func:`dense_box_counts`: the poster's box count over an explicit voxel volume.
- :func:`bruteforce_ao`: an independent AO ray tracer (every ray against every
  triangle, its own camera rays, normals and jittered-strata sampler) for
  cross-checking the Embree reference. Slow; for small meshes and images only.
- :func:`sensor_depth`: a rendered depth map degraded as an RGB-D sensor
  records it (depth-dependent noise, quantisation, holes), seeded: the input
  the sensor-depth lift (:func:`vsao_torch.methods.screen.noise_lift`) is measured on.
"""
from __future__ import annotations

import math

import numpy as np
import torch

from .voxel import unpack_voxels

__all__ = ["dense_voxels", "dense_box_counts", "bruteforce_ao", "random_march_case", "assert_same_ao", "sensor_depth",
           "SENSOR_MODELS"]


def dense_voxels(k: torch.Tensor, bins: int, thickness: int | None) -> torch.Tensor:
    """(B, 1, H, W) bin indices (-1 = none) -> (B, bins, H, W) bool: bins k..k + thickness - 1 (None: to the end)."""
    r = torch.arange(bins, device=k.device).view(1, bins, 1, 1)
    hi = torch.full_like(k, bins - 1) if thickness is None else k + thickness - 1
    return (k >= 0) & (r >= k) & (r <= hi)


def dense_box_counts(voxels: torch.Tensor, k: torch.Tensor, window) -> tuple[np.ndarray, np.ndarray]:
    """Loop oracle of :func:`~vsao_torch.methods.poster.box_counts`: the
    explicit voxel volume, padded in depth with empty bins in front and the
    last bin repeated behind. Returns (set, sampled) as (B, 1, H, W) int64."""
    P, D = window
    dense = unpack_voxels(voxels).cpu().numpy()  # (B, NB, H, W)
    B, NB, H, W = dense.shape
    r, h = P // 2, D // 2
    vol = np.concatenate([np.zeros((B, h, H, W), bool), dense, np.repeat(dense[:, -1:], h, axis=1)], axis=1)
    set_n = np.zeros((B, 1, H, W), np.int64)
    samp = np.zeros_like(set_n)
    for b in range(B):
        for i in range(H):
            for j in range(W):
                kk = int(k[b, 0, i, j])
                if kk < 0:
                    continue
                i0, i1, j0, j1 = max(i - r, 0), min(i + r, H - 1), max(j - r, 0), min(j + r, W - 1)
                box = vol[b, kk:kk + D, i0:i1 + 1, j0:j1 + 1]  # bins kk-h..kk+h in padded coordinates
                set_n[b, 0, i, j] = box.sum() - 1
                samp[b, 0, i, j] = box.size - 1
    return set_n, samp
def _intersect(o, d, v0, e1, e2, tmax):
    """Nearest t in (0, tmax) per ray over all triangles (inf = none), and the triangle index."""
    p = torch.linalg.cross(d[:, None], e2[None], dim=-1)
    det = (e1[None] * p).sum(-1)
    inv = 1.0 / torch.where(det.abs() < 1e-12, torch.full_like(det, 1e-12), det)
    s = o[:, None] - v0[None]
    u = (s * p).sum(-1) * inv
    q = torch.linalg.cross(s, e1[None].expand_as(s), dim=-1)
    v = (d[:, None] * q).sum(-1) * inv
    t = (e2[None] * q).sum(-1) * inv
    ok = (det.abs() >= 1e-12) & (u >= 0) & (v >= 0) & (u + v <= 1) & (t > 0) & (t < tmax[:, None])
    t = torch.where(ok, t, torch.full_like(t, math.inf))
    return t.min(1)


def bruteforce_ao(mesh, camera, radius, strata=32, seed=123, chunk=2048):
    """AO per pixel with strata x strata jittered cosine-weighted rays. Returns (ao, depth) (H, W) numpy."""
    g = torch.Generator().manual_seed(seed)
    tri = torch.tensor(np.asarray(mesh.triangles), dtype=torch.float64)
    v0, e1, e2 = tri[:, 0], tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
    fn = torch.linalg.cross(e1, e2, dim=-1)
    fn = fn / fn.norm(dim=1, keepdim=True).clamp_min(1e-30)
    H, W = camera.height, camera.width
    jj, ii = torch.meshgrid(torch.arange(W, dtype=torch.float64), torch.arange(H, dtype=torch.float64), indexing="xy")
    x = (jj + 0.5 - camera.cx) / camera.fx
    y = -(ii + 0.5 - camera.cy) / camera.fy
    d_cam = torch.stack([x, y, -torch.ones_like(x)], -1).reshape(-1, 3)
    pose = torch.as_tensor(camera.cam_to_world, dtype=torch.float64)
    d = d_cam @ pose[:3, :3].T
    o = pose[:3, 3].expand_as(d)
    ts, idx = [], []
    for a in range(0, len(d), chunk):
        t, k = _intersect(o[a:a + chunk], d[a:a + chunk], v0, e1, e2, torch.full((len(d[a:a + chunk]),), math.inf,
                                                                                    dtype=torch.float64))
        ts.append(t)
        idx.append(k)
    t, k = torch.cat(ts), torch.cat(idx)
    hit = torch.isfinite(t)
    n = fn[k]
    n = torch.where(((n * d).sum(1) > 0)[:, None], -n, n)
    x = o + t[:, None] * d
    ao = torch.ones(len(d), dtype=torch.float64)
    hits = hit.nonzero().squeeze(1)
    # jittered strata in [0,1)^2, fresh jitter per pixel
    sj, si = torch.meshgrid(torch.arange(strata), torch.arange(strata), indexing="xy")
    base = torch.stack([si.reshape(-1), sj.reshape(-1)], -1).double()
    eps = 1e-6 * float(np.linalg.norm(mesh.extents))
    per = max(1, chunk * 4 // (strata * strata))
    for a in range(0, len(hits), per):
        px = hits[a:a + per]
        u = (base[None] + torch.rand(len(px), strata * strata, 2, generator=g, dtype=torch.float64)) / strata
        r, phi = u[..., 0].sqrt(), 2 * math.pi * u[..., 1]
        nn = n[px]
        helper = torch.where(nn[:, :1].abs() < 0.9, torch.tensor([1.0, 0, 0], dtype=torch.float64),
                             torch.tensor([0, 1.0, 0], dtype=torch.float64))
        tt = torch.linalg.cross(nn, helper, dim=-1)
        tt = tt / tt.norm(dim=1, keepdim=True)
        bb = torch.linalg.cross(nn, tt, dim=-1)
        w = (r * phi.cos())[..., None] * tt[:, None] + (r * phi.sin())[..., None] * bb[:, None] + \
            (1 - u[..., 0]).clamp_min(0).sqrt()[..., None] * nn[:, None]
        org = (x[px] + eps * nn)[:, None].expand_as(w).reshape(-1, 3)
        w = w.reshape(-1, 3)
        occ = torch.cat([torch.isfinite(_intersect(org[b:b + chunk], w[b:b + chunk], v0, e1, e2,
                                                   torch.full((len(w[b:b + chunk]),), float(radius),
                                                              dtype=torch.float64))[0])
                         for b in range(0, len(w), chunk)])
        ao[px] = 1 - occ.reshape(len(px), -1).double().mean(1)
    depth = torch.where(hit, t, torch.zeros_like(t))
    return ao.reshape(H, W).numpy(), depth.reshape(H, W).numpy()


def random_march_case(seed, B=2, H=13, W=17, bins=128, directions=5, radius=0.6):
    """A march input the kernel tests share: random depths in [1, 4) with every
    kind of background (0, NaN, inf) and of missing normal (zero, NaN),
    per-image K and range, voxels 0.3 units thick.

    Returns:
        ``(voxels, near, far, depth, normals, K, radius, directions)``, float64.
    """
    from .voxel import depth_bins, pack_bins, thickness_bins

    g = torch.Generator().manual_seed(seed)
    depth = torch.rand(B, 1, H, W, generator=g, dtype=torch.float64) * 3 + 1
    normals = torch.nn.functional.normalize(torch.randn(B, 3, H, W, generator=g, dtype=torch.float64), dim=1)
    if H > 5 and W > 7:
        depth[0, 0, 0, :5] = 0
        depth[-1, 0, 4, 4] = float("nan")
        depth[-1, 0, 5, 5:8] = float("inf")
        normals[0, :, 2, 2] = 0  # no normal: faces the camera
        normals[0, :, 3, 3] = float("nan")
    f = torch.tensor([14.0, 19.0], dtype=torch.float64)[:B]
    K = torch.zeros(B, 3, 3, dtype=torch.float64)
    K[:, 0, 0], K[:, 1, 1] = f, f * 1.1
    K[:, 0, 2], K[:, 1, 2], K[:, 2, 2] = W / 2, H / 2, 1
    near = torch.tensor([0.8, 0.6], dtype=torch.float64)[:B]
    far = torch.tensor([4.3, 4.9], dtype=torch.float64)[:B]
    vox = pack_bins(depth_bins(depth, near, far, bins), bins, thickness_bins(0.3, near, far, bins))
    return vox, near, far, depth, normals, K, radius, directions


def assert_same_ao(got: torch.Tensor, want: torch.Tensor) -> None:
    """``got`` is ``want`` bit for bit: NaN (background) in the same pixels, equal elsewhere."""
    fg = ~torch.isnan(want)
    assert torch.equal(torch.isnan(got), ~fg)
    assert torch.equal(got[fg], want[fg]), f"{int((got[fg] != want[fg]).sum())} of {int(fg.sum())} pixels differ"


# --------------------------------------------------------------------------
# sensor-like depth (issue 22, "Sensor depth")
# --------------------------------------------------------------------------

#: Per model: axial noise std sigma(z) in metres of depth z in metres, and the quantisation.
#: ``kinect``: Kinect v1 (structured light), sigma = 0.0012 + 0.0019 (z - 0.4)^2 (Nguyen et al. 2012,
#: axial), disparity quantised to 1/8 pixel with focal x baseline 580 px x 0.075 m (Khoshelham and
#: Elberink 2012: a depth step of z^2 / (8 * 43.5) m, 1.1 cm at 2 m), stored in millimetres.
#: ``realsense``: an active stereo camera (D4xx-like), sigma = subpixel z^2 / (f b) with 0.08 px
#: subpixel error, f = 640 px, b = 0.05 m: 0.0025 z^2 (1 cm at 2 m, Intel's "< 2 % at 2 m"),
#: stored in millimetres.
SENSOR_MODELS = {
    "kinect": dict(sigma=lambda z: 0.0012 + 0.0019 * (z - 0.4) ** 2, disparity_fb=580 * 0.075, subpixel=8, unit=1e-3),
    "realsense": dict(sigma=lambda z: 0.0025 * z ** 2, disparity_fb=None, subpixel=None, unit=1e-3),
}
#: Where a depth map in scene units puts its foreground median, in metres, when no scale is given:
#: the middle of both sensors' working range (Kinect 0.8-4 m, D4xx 0.3-3 m).
SENSOR_MEDIAN_M = 2.0
#: A pixel is lost on the far side of a depth edge whose nearer neighbour is this share of the depth
#: nearer (the projector's shadow of a structured-light or active-stereo sensor).
SENSOR_EDGE_JUMP = 0.05
#: Random dropouts: this share of pixels lost alone, and seeds of 3x3 blobs at this share (about 9x
#: the pixels: specular or dark spots).
SENSOR_DROPOUT = 0.005
SENSOR_BLOBS = 0.002


def sensor_depth(depth: torch.Tensor, model: str = "kinect", seed: int = 0, metres_per_unit: float | None = None,
                 holes: bool = True, noise: bool = True) -> torch.Tensor:
    """Rendered depth as an RGB-D sensor of :data:`SENSOR_MODELS` records it.

    Args:
        depth: (B, 1, H, W) clean view-space depth in scene units, <= 0 / non-finite background.
        model: "kinect" or "realsense".
        seed: the noise and the holes are a function of it (numpy's default generator).
        metres_per_unit: the scene's scale; None: each image's foreground median at
            :data:`SENSOR_MEDIAN_M` metres.
        holes: lose the far side of depth edges and random dropouts (depth 0).
        noise: add the axial noise and quantise (False: holes only).

    Returns:
        (B, 1, H, W) float32 depth in scene units, 0 at holes and background.
    """
    spec = SENSOR_MODELS[model]
    rng = np.random.default_rng(seed)
    z = depth.detach().double().cpu().numpy()
    fg = np.isfinite(z) & (z > 0)
    z = np.where(fg, z, 0.0)
    out = np.zeros_like(z)
    B, _, H, W = z.shape
    for b in range(B):
        zb, fb = z[b, 0], fg[b, 0]
        if not fb.any():
            continue
        s = metres_per_unit if metres_per_unit is not None else SENSOR_MEDIAN_M / float(np.median(zb[fb]))
        m = zb * s  # metres
        if noise:
            m = m + rng.standard_normal(m.shape) * spec["sigma"](m)
            if spec["disparity_fb"] is not None:  # disparity quantised to 1/subpixel pixel
                q = spec["disparity_fb"] * spec["subpixel"]
                m = q / np.maximum(np.round(q / np.maximum(m, 1e-6)), 1)
            m = np.round(m / spec["unit"]) * spec["unit"]
        lost = ~fb | (m <= 0)
        if holes:
            pad = np.pad(np.where(fb, zb, np.inf), 1, constant_values=np.inf)
            for dy, dx in ((0, 1), (1, 0), (2, 1), (1, 2)):  # a nearer neighbour across an edge: in its shadow
                lost |= pad[dy:dy + H, dx:dx + W] < (1 - SENSOR_EDGE_JUMP) * zb
            lost |= rng.random((H, W)) < SENSOR_DROPOUT
            seeds = np.pad(rng.random((H, W)) < SENSOR_BLOBS, 1)
            for dy in range(3):
                for dx in range(3):
                    lost |= seeds[dy:dy + H, dx:dx + W]
        out[b, 0] = np.where(lost, 0.0, m / s)
    return torch.from_numpy(out.astype(np.float32)).to(depth.device)
