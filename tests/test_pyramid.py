"""The OR-reduced column pyramid and the pyramid traversal: the pyramid is
the brute-force OR of each cell's pixels; the traversal finds the DDA's
hits ray by ray (so its AO is the DDA's, bitwise), capped at level 0 or
not; an open plane stays unoccluded; and the cells a ray tests grow with
log R where the DDA's grow with R."""
import contextlib
import os
import functools

import numpy as np
import pytest
import torch
import trimesh

from vsao_torch import Camera, kernels, look_at, render_gbuffer
from vsao_torch.methods.pyramid import march_voxels_pyramid_torch, pyramid_rays
from vsao_torch.methods.vsao import march_voxels_dda_torch
from vsao_torch.voxel import depth_bins, pack_bins
from vsao_torch.voxel.pyramid import build_pyramid, flatten_pyramid, pyramid_levels
from vsao_torch.testing import assert_same_ao, random_march_case

from helpers import depth_and_mesh_voxels, plane_view, slab


def _flat(vox):
    """The flattened levels the pyramid kernel takes (its caller builds them)."""
    H, W = vox.shape[-2:]
    return flatten_pyramid(build_pyramid(vox.contiguous(), pyramid_levels(H, W)))


@pytest.mark.parametrize("shape", [(1, 1), (5, 7), (8, 8), (13, 17), (1, 9)])
def test_pyramid_is_the_bruteforce_or_of_each_cell(shape):
    H, W = shape
    g = torch.Generator().manual_seed(H * 100 + W)
    vox = torch.randint(-2**31, 2**31, (2, 3, H, W), generator=g, dtype=torch.int64).to(torch.int32)
    vox[vox.abs() % 3 == 0] = 0  # sparse columns, so that the OR is not all ones
    levels = build_pyramid(vox)
    assert len(levels) == pyramid_levels(H, W) + 1
    assert levels[-1].shape[-2:] == (1, 1)  # the coarsest cell covers the image
    for lvl, got in enumerate(levels):
        s = 2 ** lvl
        assert got.shape == (2, 3, -(-H // s), -(-W // s)) and got.dtype == torch.int32
        for I in range(got.shape[2]):
            for J in range(got.shape[3]):
                want = functools.reduce(lambda a, b: a | b, [vox[:, :, i, j] for i in range(I * s, min(H, I * s + s))
                                                             for j in range(J * s, min(W, J * s + s))])
                assert torch.equal(got[:, :, I, J], want), (lvl, I, J)
    table, offsets = flatten_pyramid(levels)
    lvl, b = len(levels) // 2, 1
    I, J = levels[lvl].shape[2] - 1, levels[lvl].shape[3] // 2
    row = int(offsets[lvl]) + (b * levels[lvl].shape[2] + I) * levels[lvl].shape[3] + J
    assert torch.equal(table[row * 3:row * 3 + 3], levels[lvl][b, :, I, J])
    assert int(offsets[-1]) * 3 + 3 == table.numel() and not table[-3:].any()


def test_pyramid_rejects_bad_input():
    with pytest.raises(ValueError, match="voxels"):
        build_pyramid(torch.zeros(1, 1, 4, 4))
    with pytest.raises(ValueError, match="max_level"):
        build_pyramid(torch.zeros(1, 1, 4, 4, dtype=torch.int32), max_level=-1)


CASES = [(0, 128, (13, 17), 0.6), (1, 32, (13, 17), 3.0), (2, 1024, (13, 17), 0.6), (3, 64, (1, 7), 0.6),
         (4, 128, (9, 9), 40.0)]  # radius 40: rays behind the camera, off the image, before bin 0 and past the last


@pytest.mark.parametrize("seed,bins,shape,radius", CASES)
def test_it_finds_the_dda_hits_capped_at_level_0_or_not(seed, bins, shape, radius):
    case = random_march_case(seed, B=1 if shape[0] < 5 else 2, H=shape[0], W=shape[1], bins=bins, radius=radius)
    dda = march_voxels_dda_torch(*case)
    level0 = pyramid_rays(*case, max_level=0)
    assert_same_ao(level0.ao, dda)
    pyr = pyramid_rays(*case)
    assert torch.equal(pyr.hit, level0.hit), f"{int((pyr.hit != level0.hit).sum())} rays differ"
    assert_same_ao(march_voxels_pyramid_torch(*case), dda)
    for lvl in range(1, pyramid_levels(*shape)):  # any cap between
        assert torch.equal(pyramid_rays(*case, max_level=lvl).hit, level0.hit)


def test_finds_the_dda_hits_on_a_scene_in_fewer_tests():
    """A box, a sphere and a wall on a floor, depth and mesh voxels, ray by
    ray; the kernel (where numba is installed) gives the oracle's bits on
    1 and 2 threads."""
    parts = [slab(0.0, 8.0), trimesh.creation.box((1, 1, 1)).apply_translation((-0.6, 0.5, -0.4)),
             trimesh.creation.icosphere(3, radius=0.5).apply_translation((0.7, 0.5, 0.3)),
             trimesh.creation.box((4, 2, 0.1)).apply_translation((0, 1, -1.5))]
    scene = trimesh.util.concatenate(parts)
    cam = Camera.from_fov(48, 36, 55, look_at((2.5, 2.0, 3.0), (0, 0.4, -0.3)), znear=0.05, zfar=50)
    gb = render_gbuffer(scene, cam)
    R = 1.5
    near, far, bins, voxel_grids = depth_and_mesh_voxels(scene, cam, gb, R)
    for vox in voxel_grids:
        args = (vox, near, far, gb.depth, gb.normals, gb.K, R, 8)
        dda, pyr = pyramid_rays(*args, max_level=0), pyramid_rays(*args)
        assert torch.equal(pyr.hit, dda.hit)
        assert pyr.cells.sum() < 0.8 * dda.cells.sum(), (int(pyr.cells.sum()), int(dda.cells.sum()))
        if kernels.BACKEND == "numba":
            for threads in (1, 2):
                with _threads(threads):
                    assert_same_ao(kernels.march(*args, 1, traversal="pyramid", pyramid=_flat(vox)), pyr.ao)


@pytest.mark.parametrize("eye_height,elevation,radius", [(1.0, 2.0, 3.0), (0.05, 1.0, 0.3), (0.05, 35.0, 0.3),
                                                         (1.0, 80.0, 3.0)])
def test_open_plane_is_one(eye_height, elevation, radius):
    """Exactly 1 with 24 rays (the rim of the disk 8 degrees above the
    plane), R of 3-6 camera heights, in fewer tests than the DDA: coarse
    cells over the plane hold it, and the ray must descend to pass them.
    32 x 24 (384-768 pixels of plane): the pyramid's tests are 0.30-0.35 of the DDA's (0.19-0.22 at 64 x 48)."""
    plane, cam, gb, top = plane_view(eye_height, elevation, 32, 24)
    near, far, bins, voxel_grids = depth_and_mesh_voxels(plane, cam, gb, radius)
    for vox in voxel_grids:
        args = (vox, near, far, gb.depth, gb.normals, gb.K, radius, 24)
        p, dda = pyramid_rays(*args), pyramid_rays(*args, max_level=0)
        assert (p.ao[top] == 1).all(), f"{int((p.ao[top] < 1).sum())} of {int(top.sum())} pixels below 1"
        assert p.cells.sum() < 0.5 * dda.cells.sum()


def test_cells_per_ray_grow_with_log_r():
    """A plane tilted 37 degrees from the view axis, voxelized solid behind,
    seen near-orthographically (10 px per unit); rays from a 4 x 4 block at
    its centre. As R doubles from 10 to 160 pixels the DDA's tests per ray
    double; the pyramid's grow by a step (measured 4.7, 5.8, 7.3, 8.8, 10.3
    against 10.2 ... 161.4), with the same hits (none: an open plane)."""
    H = W = 360
    n, f, c = torch.tensor([0.0, 0.6, 0.8], dtype=torch.float64), 1000.0, 80.0
    jj, ii = torch.meshgrid(torch.arange(W, dtype=torch.float64), torch.arange(H, dtype=torch.float64), indexing="xy")
    plane = (c / (n[2] - n[0] * (jj + 0.5 - W / 2) / f + n[1] * (ii + 0.5 - H / 2) / f))[None, None]  # 88 .. 116
    near, far = torch.tensor([85.0], dtype=torch.float64), torch.tensor([120.0], dtype=torch.float64)
    vox = pack_bins(depth_bins(plane, near, far, 128), 128, None)
    depth = torch.zeros_like(plane)
    depth[..., 178:182, 178:182] = plane[..., 178:182, 178:182]
    normals = n.view(1, 3, 1, 1).expand(1, 3, H, W).contiguous()
    K = torch.tensor([[[f, 0, W / 2], [0, f, H / 2], [0, 0, 1]]], dtype=torch.float64)
    fg = depth[:, 0] > 0
    pyr, dda = [], []
    for radius in (1.0, 2.0, 4.0, 8.0, 16.0):
        args = (vox, near, far, depth, normals, K, radius, 8)
        p, d = pyramid_rays(*args), pyramid_rays(*args, max_level=0)
        assert torch.equal(p.hit, d.hit) and not d.hit.any()
        pyr.append(float(p.cells.permute(1, 0, 2, 3)[:, fg].double().mean()))
        dda.append(float(d.cells.permute(1, 0, 2, 3)[:, fg].double().mean()))
    assert all(b / a > 1.7 for a, b in zip(dda, dda[1:])), dda
    steps = np.diff(pyr)
    assert (steps > 0.5).all() and (steps < 3).all() and np.ptp(steps) < 1, pyr
    assert pyr[-1] < dda[-1] / 8, (pyr, dda)


def test_pyramid_is_a_preset_traversal():
    import dataclasses

    from vsao_torch import PRESETS

    assert dataclasses.replace(PRESETS["balanced"], traversal="pyramid").traversal == "pyramid"


# ---------------------------------------------------------------------------
# the numba kernel (kernels.march(..., traversal="pyramid")): bitwise the oracle
# ---------------------------------------------------------------------------

needs_numba = pytest.mark.skipif(kernels.BACKEND != "numba", reason="numba kernels not installed")


@contextlib.contextmanager
def _threads(n):
    was = torch.get_num_threads()
    torch.set_num_threads(min(n, os.cpu_count()))
    try:
        yield
    finally:
        torch.set_num_threads(was)


@needs_numba
@pytest.mark.parametrize("seed,bins,shape,radius", CASES + [(5, 256, (24, 31), 12.0), (6, 96, (40, 7), 1.5)])
@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_kernel_is_bitwise_the_oracle(seed, bins, shape, radius, dtype):
    """float64 and float32 depth and normals (the kernel reads them as they
    come and widens each value, as the oracle's ``.double()``), 1 and 2 threads."""
    from vsao_torch.kernels.march_cpu import oriented_ao_numba

    vox, near, far, depth, normals, K, R, M = random_march_case(seed, B=1 if shape[0] < 5 else 2, H=shape[0],
                                                                W=shape[1], bins=bins, radius=radius)
    case = (vox, near, far, depth.to(dtype), normals.to(dtype), K, R, M)
    want = march_voxels_pyramid_torch(*case)
    for threads in (1, 2):
        with _threads(threads):
            assert_same_ao(oriented_ao_numba(*case, 1, traversal="pyramid", pyramid=_flat(vox)), want)


@needs_numba
def test_kernel_on_empty_images():
    from vsao_torch.kernels.march_cpu import oriented_ao_numba

    vox, near, far, depth, normals, K, R, M = random_march_case(7)
    out = oriented_ao_numba(vox, near, far, torch.zeros_like(depth), normals, K, R, M, 1, traversal="pyramid",
                            pyramid=_flat(vox))
    assert out.shape == depth.shape and out.dtype == torch.float64 and out.isnan().all()
    none = oriented_ao_numba(vox[:, :, :0], near, far, depth[:, :, :0], normals[:, :, :0], K, R, M, 1,
                             traversal="pyramid", pyramid=_flat(vox[:, :, :0]))
    assert none.shape == (2, 1, 0, 17)


@needs_numba
def test_kernel_compiles_once_per_dtype_combination():
    """Shapes, radii and ray counts reuse one compiled version per
    combination of input and compute dtypes (a cold cache compiles each)."""
    from vsao_torch.kernels import march_cpu

    for seed, (B, H, W) in enumerate([(1, 4, 5), (2, 13, 17)]):
        vox, near, far, depth, normals, K, radius, directions = random_march_case(seed, B=B, H=H, W=W)
        for dt in (torch.float32, torch.float64):
            args = (vox, near, far, depth.to(dt), normals.to(dt), K, radius + seed, directions + seed, 1)
            for compute in (torch.float32, torch.float64):
                march_cpu.oriented_ao_numba(*args, dtype=compute, traversal="pyramid", pyramid=_flat(vox))
    # depth, normals (fields of the third argument, a march_cpu._Pixels), output; the pyramid's versions
    sigs = [sig for sig in march_cpu._march_exact_rows.signatures if sig[3].instance_class is march_cpu._Pyramid]
    keys = [(sig[2].types[2], sig[2].types[3], sig[-1]) for sig in sigs]
    assert sigs and len(keys) == len(set(keys)), sigs


@needs_numba
def test_kernel_asks_for_its_levels():
    """The kernel takes the levels from its caller (the voxel stage builds them) and says so when missing."""
    from vsao_torch.kernels.march_cpu import oriented_ao_numba

    with pytest.raises(ValueError, match="needs `pyramid`"):
        oriented_ao_numba(*random_march_case(8), 1, traversal="pyramid")
