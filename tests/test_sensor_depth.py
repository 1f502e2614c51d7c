"""Sensor depth (issue 22): noise measured from the depth itself, and the
lift that keeps flat noisy surfaces from occluding themselves
(:func:`vsao_torch.methods.screen.sensor_inputs`, ``OrientedPreset.sensor_bias``),
on real renders degraded by :func:`vsao_torch.testing.sensor_depth`."""
import pytest
import torch
import torch.nn.functional as F

import vsao_torch as vs
from vsao_torch import normals_from_depth, render_gbuffer, voxel_ao
from vsao_torch.methods.screen import depth_noise
from vsao_torch.scenes import _floor, _orbit
from vsao_torch.testing import sensor_depth

W, H = 64, 48
R = 1.0


@pytest.fixture(scope="module")
def plane():
    """An open plane seen from 6 units at 35 degrees (the suite's open_plane at 128 x 96: at 64 x 48 a
    pixel spans so much more than the noise that the plane does not darken even without the lift)."""
    cam = _orbit((0, 0, 0), 6.0, (30,), 35, 128, 96)
    return render_gbuffer(_floor(40.0), cam)


def test_rendered_depth_measures_no_noise_and_sensor_depth_its_own(plane):
    assert (depth_noise(plane.depth) == 0).all()
    mesh, cam = vs.demo_scene(W, H)
    assert (depth_noise(render_gbuffer(mesh, cam).depth) == 0).all()
    # Gaussian noise of a known std (no quantisation, no holes): the estimate within 25 %
    z = plane.depth.double()
    fg = z > 0
    sigma = 0.004 * z
    noisy = torch.where(fg, z + sigma * torch.randn(z.shape, generator=torch.Generator().manual_seed(0),
                                                    dtype=torch.float64), z)
    est = depth_noise(noisy)
    ratio = (est[fg] / sigma[fg]).median()
    assert 0.75 < ratio < 1.25, ratio


def test_clean_depth_keeps_its_ao_bit_for_bit(plane):
    mesh, cam = vs.demo_scene(W, H)
    gb = render_gbuffer(mesh, cam)
    for d, n, K in ((gb.depth, gb.normals, gb.K), (gb.depth, None, gb.K), (plane.depth, None, plane.K)):
        assert torch.equal(voxel_ao(d, n, K, radius=R), voxel_ao(d, n, K, radius=R, sensor_bias=0))
    assert torch.equal(voxel_ao(gb.depth, gb.normals, gb.K, radius=R, differentiable="soft"),
                       voxel_ao(gb.depth, gb.normals, gb.K, radius=R, differentiable="soft", sensor_bias=0))


@pytest.mark.parametrize("model", ["kinect", "realsense"])
def test_a_noisy_flat_plane_stays_open(plane, model):
    """Mean AO over the pixels with depth, measured (128x96, seeds 0-2, clean AO 1.000): `sensor_bias`
    3 (the default) 0.9999 (Kinect) and 0.997-0.998 (RealSense), the soft march 0.9998 and 0.999;
    off: 0.970 and 0.918-0.921. Asserted with margin."""
    for seed in range(3):
        d = sensor_depth(plane.depth, model, seed=seed)
        n = normals_from_depth(d, plane.K)
        has = d > 0
        on = voxel_ao(d, n, plane.K, radius=R)[has].mean()
        off = voxel_ao(d, n, plane.K, radius=R, sensor_bias=0)[has].mean()
        assert on >= 0.99 > 0.98 > off, (on, off)
        soft = voxel_ao(d, n, plane.K, radius=R, differentiable="soft")[has].mean()
        assert soft >= 0.99, soft


def test_holes_do_not_darken_their_neighbours(plane):
    """Holes alone (depth 0 at dropouts; no noise): a hole is background, which occludes nothing, so
    the pixels next to one keep the plane's AO (1 within a ray of the rotated set)."""
    d = sensor_depth(plane.depth, "kinect", seed=0, noise=False)
    hole = (d == 0) & (plane.depth > 0)
    assert hole.sum() > 20
    near = (F.max_pool2d(hole.float(), 3, 1, 1) > 0) & (d > 0)
    ao = voxel_ao(d, None, plane.K, radius=R)
    clean = voxel_ao(plane.depth, None, plane.K, radius=R)
    assert ao[near].mean() >= clean[near].mean() - 0.005 and ao[near].min() >= 0.9


def test_sensor_bias_is_a_checked_preset_field():
    for bad in (-1.0, float("inf"), True, "3"):
        with pytest.raises(ValueError, match="sensor_bias"):
            vs.PRESETS["balanced"].__class__(directions=8, steps=16, bins_per_radius=48, sensor_bias=bad)
