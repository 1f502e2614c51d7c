import numpy as np
import pytest
import torch
import trimesh

from vsao_torch import Camera, look_at, mae, reference_ao
from vsao_torch.testing import bruteforce_ao


def _quad(size, transform=None):
    m = trimesh.Trimesh([[-size, 0, -size], [size, 0, -size], [size, 0, size], [-size, 0, size]],
                        [[0, 2, 1], [0, 3, 2]], process=False)
    return m.apply_transform(transform) if transform is not None else m


def test_open_plane_is_one():
    cam = Camera.from_fov(16, 12, 60, look_at((0, 3, 0.1), (0, 0, 0)))
    r = reference_ao(_quad(100), cam, radius=50.0, spp=64)
    fg = r.depth > 0
    assert fg.all() and (r.ao == 1).all() and (r.stderr == 0).all()


def test_floor_beside_infinite_wall_is_half():
    floor = _quad(1e4)
    wall = _quad(1e4, trimesh.transformations.rotation_matrix(np.pi / 2, (0, 0, 1)))  # plane x = 0
    # One pixel looking straight down at the floor point (1, 0, 0), 1 unit from the wall.
    cam = Camera(1, 1, 100.0, 100.0, 0.5, 0.5, cam_to_world=look_at((1, 2, 0), (1, 0, 0), up=(0, 0, -1)))
    r = reference_ao([floor, wall], cam, radius=1e6, spp=4096, seed=3)
    a, se = float(r.ao), float(r.stderr)
    assert abs(a - 0.5) < max(4 * se, 0.003), (a, se)


def test_inside_closed_box_is_zero():
    box = trimesh.creation.box((4, 4, 4))
    cam = Camera.from_fov(12, 10, 80, look_at((0.5, 0.2, 0.3), (0, -2, 0)))
    r = reference_ao(box, cam, radius=100.0, spp=64)
    assert (r.depth > 0).all() and (r.ao == 0).all()


def test_deterministic_for_a_seed_and_converges(bunny_on_floor):
    scene, cam_at = bunny_on_floor
    cam = cam_at(32, 24)
    a = reference_ao(scene, cam, 0.5, spp=64, seed=7)
    b = reference_ao(scene, cam, 0.5, spp=64, seed=7)
    c = reference_ao(scene, cam, 0.5, spp=64, seed=8)
    assert torch.equal(a.ao, b.ao) and not torch.equal(a.ao, c.ao)
    truth = reference_ao(scene, cam, 0.5, spp=4096, seed=99)
    fg = truth.depth > 0
    errs, reported = [], []
    for spp in (16, 64, 256):
        r = reference_ao(scene, cam, 0.5, spp=spp, seed=spp)
        errs.append(float(((r.ao - truth.ao)[fg] ** 2).mean().sqrt()))
        reported.append(float((r.stderr[fg] ** 2).mean().sqrt()))
    assert errs[0] > errs[1] > errs[2]
    # the reported error tracks the measured one (within a factor of 3)
    for e, s in zip(errs, reported):
        assert s / 3 < e < 3 * s, (errs, reported)


def test_agrees_with_independent_tracer(bunny_on_floor):
    """16x12 (89 pixels of bunny and floor): the brute-force tracer (pure torch, every ray against every
    triangle) costs pixels x 256 rays x 914 triangles; its MAE to the reference is 0.003 there as at 32x24."""
    scene, cam_at = bunny_on_floor
    cam = cam_at(16, 12)
    ao_b, d_b = bruteforce_ao(scene, cam, 0.5, strata=16)
    r = reference_ao(scene, cam, 0.5, spp=256)
    d = r.depth[0, 0].numpy()
    fg = (d > 0) & (d_b > 0)
    assert ((d > 0) != (d_b > 0)).sum() <= 2
    assert np.abs(d - d_b)[fg].max() < 1e-4
    assert mae(r.ao, ao_b, fg) <= 0.01


def test_radius_zero_is_unoccluded():
    cam = Camera.from_fov(12, 10, 80, look_at((0.5, 0.2, 0.3), (0, -2, 0)))
    r = reference_ao(trimesh.creation.box((4, 4, 4)), cam, radius=0.0, spp=16)
    assert (r.ao == 1).all() and (r.stderr == 0).all()


@pytest.mark.parametrize("kw,msg", [(dict(radius=float("nan")), "radius"), (dict(radius=-1.0), "radius"),
                                     (dict(spp=0), "spp"), (dict(spp=8, replicates=3), "replicates")])
def test_bad_arguments_name_themselves(kw, msg):
    args = dict(radius=1.0, spp=8) | kw
    with pytest.raises(ValueError, match=msg):
        reference_ao(trimesh.creation.box(), Camera.from_fov(4, 4), **args)


def test_threads_and_chunks_change_nothing(bunny_on_floor):
    """Only speed depends on the thread pool and the chunk size: the same bits."""
    scene, cam_at = bunny_on_floor
    cam = cam_at(24, 18)
    base = reference_ao(scene, cam, 0.5, spp=32, seed=5, threads=1)
    for kw in (dict(threads=2), dict(threads=3, rays_per_chunk=64), dict(threads=1, rays_per_chunk=1 << 21)):
        r = reference_ao(scene, [cam], 0.5, spp=32, seed=5, **kw)
        assert torch.equal(r.ao, base.ao) and torch.equal(r.stderr, base.stderr) and torch.equal(r.depth, base.depth)
    with pytest.raises(ValueError, match="threads"):
        reference_ao(scene, cam, 0.5, spp=8, threads=0)
