"""The oriented march at grazing incidence, against values the AO definition
gives exactly: an open plane is unoccluded (A = 1), and a floor under a
parallel ceiling at height c < R has A = (c / R)^2 (a cosine-weighted ray at
angle theta from the normal reaches the ceiling within R when
cos(theta) > c / R, and cos^2(theta) is uniform on [0, 1])."""
import pytest
import torch
import trimesh

from vsao_torch import Camera, kernels, look_at, render_gbuffer, voxel_ao
from vsao_torch.methods.vsao import march_voxels_torch
from vsao_torch.voxel import depth_bins, fit_voxel_range, pack_bins, thickness_bins, voxelize_mesh_embree
from vsao_torch.testing import assert_same_ao, random_march_case

from helpers import depth_and_mesh_voxels, plane_view, slab, world_up

R = 0.3


def _mesh_voxel_ao(scene, cam, gb, preset, **kw):
    from vsao_torch import PRESETS

    near, far, bins = fit_voxel_range(gb.depth, R, PRESETS[preset].bins_per_radius)
    vox = voxelize_mesh_embree(scene, cam, near, far, bins, solid=True)
    return voxel_ao(gb.depth, gb.normals, gb.K, radius=R, preset=preset, voxels=vox, near=near, far=far, **kw)


@pytest.mark.parametrize("eye_height,elevation", [(1.0, 2.0), (1.0, 5.0), (0.05, 1.0), (0.05, 3.0)])
@pytest.mark.parametrize("preset", ["fast", "accurate"])
def test_open_plane_at_grazing_incidence_is_one(preset, eye_height, elevation):
    """A column stores the plane at its pixel centre's depth, while at 2 degrees
    a distant pixel spans tens of R of it: the lift must clear 0.71 of a
    pixel's footprint. Capped at R / 4 it did not, and 10-12 % of the plane's
    pixels in the 1 m views saw themselves."""
    plane, cam, gb, top = plane_view(eye_height, elevation, 96, 72)
    assert top.float().mean() > 0.3
    for ao in (voxel_ao(gb.depth, gb.normals, gb.K, radius=R, preset=preset, blur=False),
               _mesh_voxel_ao(plane, cam, gb, preset, blur=False)):
        assert (ao[top] == 1).all(), f"{int((ao[top] < 1).sum())} of {int(top.sum())} pixels below 1"


def _floor_and_ceiling(eye_height, c=0.15, W=96, H=72):
    scene = trimesh.util.concatenate([slab(0.0), slab(c + 0.1)])  # the ceiling's underside at height c
    cam = Camera.from_fov(W, H, 70, look_at((0, eye_height, 0), (0.3, eye_height, -5)), znear=0.01, zfar=100)
    return scene, cam


@pytest.mark.parametrize("eye_height", [0.03, 0.1])
@pytest.mark.parametrize("preset", ["fast", "accurate"])
def test_floor_under_a_ceiling_at_grazing_incidence(preset, eye_height):
    """Mesh layers, camera between the planes just above the floor: the floor's
    mean AO (away from the image sides, where rays leave the image) is
    (c / R)^2 = 0.25 within 0.07 (measured 0.19-0.22: at grazing incidence
    a column stores the ceiling from its centre's depth on, a little nearer
    than the ceiling is across the pixel). Before the lift was derived along
    the normal it was 0.03-0.07: the floor's rays started R / 4 up, half way
    to the ceiling."""
    c = 0.15
    scene, cam = _floor_and_ceiling(eye_height, c)
    gb = render_gbuffer(scene, cam)
    floor = (gb.depth > 0.6) & (gb.depth < 4) & (world_up(gb, cam) > 0.99)
    floor[..., :20] = False
    floor[..., -20:] = False
    assert floor.sum() > 100
    ao = _mesh_voxel_ao(scene, cam, gb, preset)
    assert abs(float(ao[floor].mean()) - (c / R) ** 2) < 0.07, float(ao[floor].mean())


@pytest.mark.skipif(kernels.BACKEND != "numba", reason="numba kernels not installed")
def test_kernel_is_the_oracle_at_grazing_incidence():
    """Bitwise, float64, on the grazing floor-and-ceiling view (lifts of every size)."""
    scene, cam = _floor_and_ceiling(0.05)
    gb = render_gbuffer(scene, cam)
    near, far, bins = fit_voxel_range(gb.depth, R, 12)
    vox = pack_bins(depth_bins(gb.depth, near, far, bins), bins, thickness_bins(0.5 * R, near, far, bins))
    args = (vox, near, far, gb.depth, gb.normals, gb.K, R, 6, 6)
    a, b = kernels.march(*args), march_voxels_torch(*args)
    fg = ~torch.isnan(b)
    assert torch.equal(torch.isnan(a), ~fg) and torch.equal(a[fg], b[fg])


# ---------------------------------------------------------------------------
# the exact column traversal (traversal="dda")
# ---------------------------------------------------------------------------

needs_numba = pytest.mark.skipif(kernels.BACKEND != "numba", reason="numba kernels not installed")


@needs_numba
@pytest.mark.parametrize("seed,bins,shape,radius", [(0, 128, (13, 17), 0.6), (1, 32, (13, 17), 0.6),
                                                     (2, 1024, (13, 17), 0.6), (3, 64, (1, 7), 0.6),
                                                     (4, 128, (9, 9), 40.0)])
def test_dda_kernel_is_bitwise_the_oracle(seed, bins, shape, radius):
    # radius 40: rays behind the camera, off the image, before bin 0 and past the last bin
    from vsao_torch.kernels.march_cpu import oriented_ao_numba

    case = random_march_case(seed, B=1 if shape[0] < 5 else 2, H=shape[0], W=shape[1], bins=bins, radius=radius)
    assert_same_ao(oriented_ao_numba(*case, 1, traversal="dda"), march_voxels_torch(*case, 1, traversal="dda"))


@needs_numba
def test_dda_kernel_is_bitwise_the_oracle_at_grazing_incidence():
    from vsao_torch.kernels.march_cpu import oriented_ao_numba

    scene, cam = _floor_and_ceiling(0.05, W=48, H=36)  # bitwise at any size: half the oracle's rays of 96 x 72
    gb = render_gbuffer(scene, cam)
    near, far, bins = fit_voxel_range(gb.depth, R, 24)
    vox = voxelize_mesh_embree(scene, cam, near, far, bins, solid=True)
    args = (vox, near, far, gb.depth, gb.normals, gb.K, R, 6, 1)
    assert_same_ao(oriented_ao_numba(*args, traversal="dda"), march_voxels_torch(*args, traversal="dda"))


@needs_numba
@pytest.mark.parametrize("seed,bins", [(0, 128), (1, 32)])
def test_dda_is_the_limit_of_ever_finer_steps(seed, bins):
    """The same rays sampled at 5000 points (each testing half a step back in
    its own column, so almost a point) find what the exact traversal finds:
    the same AO on >= 99 % of the pixels (measured 99.8 %), the traversal
    never finding less on average."""
    from vsao_torch.kernels.march_cpu import oriented_ao_numba

    case = random_march_case(seed, bins=bins, directions=8)
    dda = oriented_ao_numba(*case, 1, traversal="dda")
    fine = oriented_ao_numba(*case, 5000)
    fg = ~torch.isnan(dda)
    assert (dda[fg] == fine[fg]).double().mean() >= 0.99
    assert (fine[fg] - dda[fg]).mean() >= -1e-3


@needs_numba
def test_dda_sees_a_thin_wire_that_steps_skip():
    """A wire one pixel wide and one bin deep, 0.4 in front of a fronto-parallel
    plane, R = 15 pixels: 6 steps jump over its column on half the rays that
    cross it (occlusion 0.023 against 0.046); the traversal finds all of them
    (the same AO as 5000 steps)."""
    from vsao_torch.kernels.march_cpu import oriented_ao_numba

    H = W = 24
    depth = torch.full((1, 1, H, W), 2.0, dtype=torch.float64)
    normals = torch.zeros(1, 3, H, W, dtype=torch.float64)
    normals[:, 2] = 1
    K = torch.tensor([[[20.0, 0, 12], [0, 20.0, 12], [0, 0, 1]]], dtype=torch.float64)
    near, far, bins = torch.tensor([1.0], dtype=torch.float64), torch.tensor([3.0], dtype=torch.float64), 128
    vox = pack_bins(depth_bins(depth, near, far, bins), bins, 1)
    k = int((1.6 - 1.0) / 2.0 * bins)  # the wire's bin, in column 12 of every row
    vox[0, k // 32, :, 12] |= 1 << (k % 32)
    args = (vox, near, far, depth, normals, K, 1.5, 12)
    dda = march_voxels_torch(*args, 1, traversal="dda")[0, 0]
    steps6 = oriented_ao_numba(*args, 6)[0, 0]
    fine = oriented_ao_numba(*args, 5000)[0, 0]
    near_wire = torch.zeros(H, W, dtype=torch.bool)
    near_wire[4:20, 6:19] = True
    near_wire[:, 12] = False
    assert torch.equal(dda[near_wire], fine[near_wire])
    assert 1 - dda[near_wire].mean() > 0.04
    assert (1 - steps6[near_wire].mean()) < 0.7 * (1 - dda[near_wire].mean())


@pytest.mark.parametrize("eye_height,elevation", [(1.0, 2.0), (0.05, 1.0), (0.05, 35.0), (0.05, 70.0)])
def test_dda_open_plane_is_one(eye_height, elevation):
    """Exactly 1 also where the step march's half-step intervals reach the
    plane's own bins in strong perspective (camera 5 cm above the plane, R =
    6 camera heights, 35 and 70 degrees: 0.2-0.4 % of its pixels lose a ray). 32 x 24: the torch oracle's
    cost is per pixel and exactly 1 is exactly 1 at any size."""
    plane, cam, gb, top = plane_view(eye_height, elevation, 32, 24)
    near, far, bins, voxel_grids = depth_and_mesh_voxels(plane, cam, gb, R)
    for vox in voxel_grids:
        ao = march_voxels_torch(vox, near, far, gb.depth, gb.normals, gb.K, R, 12, 1, traversal="dda")
        assert (ao[top] == 1).all(), f"{int((ao[top] < 1).sum())} of {int(top.sum())} pixels below 1"


def test_traversal_is_a_checked_preset_field():
    import dataclasses

    from vsao_torch import PRESETS

    assert all(PRESETS[p].traversal == "steps" for p in ("fast", "balanced", "accurate"))
    assert dataclasses.replace(PRESETS["fast"], traversal="dda").traversal == "dda"
    with pytest.raises(ValueError, match="traversal"):
        dataclasses.replace(PRESETS["fast"], traversal="walk")
    with pytest.raises(ValueError, match="traversal"):
        march_voxels_torch(*random_march_case(0, B=1, H=4, W=4), 3, traversal="walk")
