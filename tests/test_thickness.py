"""The depth-only thickness model (vsao_torch.voxel.thickness): the extent of the surface through a
pixel pinned to analytic values, the map packed per pixel by every backend bit for bit, and what it
is for: the floor under a thin part over it is lit as the ray tracer says, not shut by a slab."""
import dataclasses
import math

import numpy as np
import pytest
import torch
import trimesh

from vsao_torch import Camera, kernels, look_at, render_gbuffer
from vsao_torch.constants import THICKNESS_FLOOR
from vsao_torch.methods.presets import PRESETS
from vsao_torch.methods.soft import soft_oriented_ao
from vsao_torch.methods.vsao import oriented_ao
from vsao_torch.reference import reference_ao
from vsao_torch.voxel import depth_thickness, pack_bins, surface_extent, thickness_bins
from vsao_torch.voxel.pack import pack_bins_torch

K = torch.tensor([[[50.0, 0, 20], [0, 40.0, 15], [0, 0, 1]]], dtype=torch.float64)


def _facing(depth):
    n = torch.zeros(depth.shape[0], 3, *depth.shape[2:], dtype=torch.float64)
    n[:, 2] = 1.0
    return n


def test_a_facing_plane_spans_the_image_and_a_strip_its_own_width():
    depth = torch.full((1, 1, 30, 40), 4.0, dtype=torch.float64)
    e = surface_extent(depth, _facing(depth), K)
    # The whole image is one run: rows of 40 px, columns of 30 px, each px z / f wide.
    assert torch.allclose(e, torch.full_like(e, min(40 * 4.0 / 50.0, 30 * 4.0 / 40.0)))
    depth[..., 10:13] = 2.0  # a strip 3 px wide, 2 units nearer: a silhouette on either side
    e = surface_extent(depth, _facing(depth), K)
    assert torch.allclose(e[..., 10:13], torch.full_like(e[..., 10:13], 3 * 2.0 / 50.0))
    assert torch.allclose(e[..., 13:], torch.full_like(e[..., 13:], min(27 * 4.0 / 50.0, 30 * 4.0 / 40.0)))
    depth[0, 0, 5, 20] = 0.0  # background is no surface, and cuts its row (13..19: 7 px) and column
    e = surface_extent(depth, _facing(depth), K)
    assert torch.isnan(e[0, 0, 5, 20]) and torch.allclose(e[0, 0, 5, 19], torch.tensor(7 * 4.0 / 50.0, dtype=torch.float64))


def test_a_rendered_slanted_floor_is_one_surface():
    """Creases and perspective do not cut a run: a floor at 20 degrees keeps its whole width."""
    floor = trimesh.creation.box((40, 0.1, 40), trimesh.transformations.translation_matrix((0, -0.05, 0)))
    cam = Camera.from_fov(64, 48, 60, look_at((0, 2.0, 5.5), (0, 0, 0)), znear=0.05, zfar=100)
    gb = render_gbuffer(floor, cam)
    fg = gb.depth > 0
    assert fg.float().mean() > 0.5
    e = surface_extent(gb.depth, gb.normals, gb.K)
    width = gb.depth * 64 / float(gb.K[0, 0, 0])  # the image's width at each pixel's depth
    rows = fg.sum(3, keepdim=True).expand_as(fg)
    full = fg & (rows == 64)
    # the extent is the shorter run: the whole row, or the whole column of floor below the horizon
    cols = fg.sum(2, keepdim=True).expand_as(fg) * gb.depth / float(gb.K[0, 1, 1])
    assert torch.allclose(e[full], torch.minimum(width, cols)[full].double(), rtol=1e-5)


def test_the_thickness_is_the_extent_clamped():
    depth = torch.full((1, 1, 30, 40), 4.0, dtype=torch.float64)
    depth[..., 10:12] = 2.0
    t = depth_thickness(depth, _facing(depth), K, 1.0, per_extent=1.5, cap=0.5)
    assert torch.allclose(t[..., 10:12], torch.full_like(t[..., 10:12], max(1.5 * 2 * 2.0 / 50.0, THICKNESS_FLOOR)))
    assert torch.allclose(t[..., 20:], torch.full_like(t[..., 20:], 0.5))  # wide: the cap
    assert depth_thickness(depth, _facing(depth), K, 1.0, per_extent=None, cap=0.5) == 0.5  # the constant slab
    cap = torch.tensor([0.5], dtype=torch.float64, requires_grad=True)  # a fitted cap keeps its gradient
    depth_thickness(depth, _facing(depth), K, 1.0, per_extent=1.5, cap=cap).nansum().backward()
    assert cap.grad.item() == (30 * 40 - 30 * 2)


def test_a_thickness_per_pixel_packs_bitwise_on_every_backend():
    g = torch.Generator().manual_seed(3)
    k = torch.randint(-1, 96, (2, 1, 7, 9), generator=g)
    t = torch.randint(1, 120, (2, 1, 7, 9), generator=g)
    want = pack_bins_torch(k, 96, t)
    # the oracle, pixel by pixel
    for b, i, j in ((0, 0, 0), (1, 6, 8), (0, 3, 4)):
        col = pack_bins_torch(k[b:b + 1, :, i:i + 1, j:j + 1], 96, int(t[b, 0, i, j]))
        assert torch.equal(want[b:b + 1, :, i:i + 1, j:j + 1], col)
    assert torch.equal(kernels.pack_bins(k, 96, t), want)
    # one per image and one per pixel agree where the map is constant per image
    per_image = torch.tensor([5, 40])
    assert torch.equal(kernels.pack_bins(k, 96, per_image[:, None, None, None].expand(2, 1, 7, 9).contiguous()),
                       pack_bins_torch(k, 96, per_image))
    with pytest.raises(ValueError, match="one per pixel"):
        pack_bins(k, 96, t[:, :, :3].contiguous())


def _legs_over_floor(width=64, height=48):
    """Four bars 4 cm across standing over a floor under a 1 cm board, seen from the side: what the
    constant slab of 0.5 R shuts (the floor between and behind the legs)."""
    parts = [trimesh.creation.box((6, 0.1, 6), trimesh.transformations.translation_matrix((0, -0.05, 0)))]
    parts += [trimesh.creation.box((0.04, 0.8, 0.04), trimesh.transformations.translation_matrix((x, 0.4, z)))
              for x in (-0.3, 0.3) for z in (-0.3, 0.3)]
    parts.append(trimesh.creation.box((0.7, 0.01, 0.7), trimesh.transformations.translation_matrix((0, 0.805, 0))))
    mesh = trimesh.util.concatenate(parts)
    cam = Camera.from_fov(width, height, 50, look_at((1.2, 0.9, 1.8), (0, 0.35, 0)), znear=0.05, zfar=30)
    return mesh, cam


def test_the_floor_under_thin_legs_is_lit_as_the_ray_tracer_says():
    mesh, cam = _legs_over_floor()
    radius = 0.4
    gb = render_gbuffer(mesh, cam)
    ref = reference_ao(mesh, cam, radius, spp=256, seed=5).ao
    fg = gb.depth > 0
    extent = PRESETS["balanced"]  # the default: the extent model
    slab = dataclasses.replace(extent, thickness_per_extent=None)  # 0.1's constant slab of 0.5 R
    err = {name: float((oriented_ao(gb.depth, gb.normals, gb.K, radius=radius, config=cfg) - ref)[fg].abs().mean())
           for name, cfg in (("slab", slab), ("extent", extent))}
    # measured: slab 0.0132, extent 0.0054 (64 x 48, 256 spp)
    assert err["extent"] < 0.6 * err["slab"], err


def test_the_soft_march_reads_the_same_map_and_tends_to_the_hard_one():
    mesh, cam = _legs_over_floor(40, 30)
    gb = render_gbuffer(mesh, cam)
    cfg = dataclasses.replace(PRESETS["balanced"], thickness_per_extent=1.0, thickness_per_radius=1.0)
    hard = oriented_ao(gb.depth, gb.normals, gb.K, radius=0.4, config=cfg)
    fg = gb.depth > 0
    gaps = []
    for s in (0.02, 0.002):
        soft = soft_oriented_ao(gb.depth, gb.normals, gb.K, radius=0.4, config=dataclasses.replace(cfg, softness=s))
        gaps.append(float((soft - hard)[fg].abs().mean()))
    assert gaps[1] < gaps[0] and gaps[1] < 0.01, gaps
    depth = gb.depth.double().requires_grad_()
    soft_oriented_ao(depth, gb.normals, gb.K, radius=0.4, config=cfg).sum().backward()
    assert torch.isfinite(depth.grad).all() and depth.grad[fg].abs().max() > 0


def test_the_map_in_bins_is_one_per_pixel_in_each_images_grid():
    t = torch.tensor([[[[0.25, 1.0]]], [[[0.25, float("nan")]]]], dtype=torch.float64)
    bins = thickness_bins(t, torch.tensor([1.0, 1.0]), torch.tensor([3.0, 5.0]), 64)
    # bins of 2/64 and 4/64: 0.25 -> 8 and 4 bins, 1.0 -> 32; background (NaN) -> 1
    assert bins.tolist() == [[[[8, 32]]], [[[4, 1]]]]
    assert math.isclose(float(thickness_bins(0.25, 1.0, 3.0, 64)), 8)


def test_the_retired_fitted_preset_warns_and_is_balanced():
    """`fitted` lost to `balanced` held out by scene (issue 22): its name stays for scripts, meaning balanced."""
    mesh, cam = _legs_over_floor(24, 18)
    gb = render_gbuffer(mesh, cam)
    want = oriented_ao(gb.depth, gb.normals, gb.K, radius=0.4, config=PRESETS["balanced"])
    from vsao_torch import voxel_ao

    with pytest.warns(DeprecationWarning, match="retired and now means 'balanced'"):
        got = voxel_ao(gb.depth, gb.normals, gb.K, radius=0.4, preset="fitted")
    assert torch.equal(got, want)
