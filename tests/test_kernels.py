"""The fused kernels against the readable oracles they replace: the march
bitwise against the torch march in float64, the rasterizing mesh voxelizer
against Embree's multi-hit voxelizer within stated tolerances."""
import math
import os

import pytest
import torch

import vsao_torch as vs
from vsao_torch import kernels
from vsao_torch.methods.vsao import march_voxels_torch
from vsao_torch.voxel import depth_bins, fit_voxel_range, pack_bins, thickness_bins, unpack_voxels, voxelize_mesh_embree
from vsao_torch.testing import assert_same_ao, random_march_case

pytestmark = pytest.mark.skipif(kernels.BACKEND != "numba", reason="numba kernels not installed")


def _random_case(seed, steps=7, **kw):
    """:func:`vsao_torch.testing.random_march_case` with a step count."""
    return (*random_march_case(seed, **kw), steps)


def _bitwise(a, b):
    assert a.shape == b.shape and a.dtype == b.dtype == torch.float64
    assert_same_ao(a, b)


@pytest.mark.parametrize("bins", [32, 64, 128, 1024])
@pytest.mark.parametrize("seed", [0, 1])
def test_march_kernel_is_bitwise_the_torch_march(seed, bins):
    case = _random_case(seed, bins=bins)
    _bitwise(kernels.march(*case), march_voxels_torch(*case))


@pytest.mark.parametrize("shape,radius", [((1, 1), 0.6), ((1, 7), 0.6), ((7, 1), 0.6), ((9, 9), 40.0)])
def test_march_kernel_tiny_images_and_long_rays(shape, radius):
    # radius 40: points behind the camera, off the image, before bin 0 and past the last bin
    case = _random_case(3, B=1, H=shape[0], W=shape[1], radius=radius, steps=5)
    _bitwise(kernels.march(*case), march_voxels_torch(*case))


@pytest.mark.parametrize("preset", ["fast", "balanced", "accurate"])
def test_march_kernel_on_a_real_render(preset):
    mesh, cam = vs.demo_scene(96, 72)
    gb = vs.render_gbuffer(mesh, cam)
    p = vs.PRESETS[preset]
    near, far, bins = fit_voxel_range(gb.depth, 1.0, p.bins_per_radius)
    vox = pack_bins(depth_bins(gb.depth, near, far, bins), bins, thickness_bins(0.5, near, far, bins))
    args = (vox, near, far, gb.depth, gb.normals, gb.K, 1.0, p.directions, p.steps)
    _bitwise(kernels.march(*args), march_voxels_torch(*args))


@pytest.mark.parametrize("traversal", ["steps", "dda"])
@pytest.mark.parametrize("depth_dtype,normals_dtype", [(torch.float32, torch.float32), (torch.float32, torch.float64),
                                                       (torch.float16, torch.bfloat16)])
def test_march_kernel_reads_narrow_inputs_as_the_oracle_widens_them(depth_dtype, normals_dtype, traversal):
    """Depth and normals as renders give them (float32), mixed, or half types:
    the kernel widens each value in registers, the oracle converts the arrays
    with .double(); the same bits either way."""
    from vsao_torch.kernels.march_cpu import oriented_ao_numba

    vox, near, far, depth, normals, K, radius, directions, steps = _random_case(4)
    depth, normals, K = depth.to(depth_dtype), normals.to(normals_dtype), K.float()
    args = (vox, near, far, depth, normals, K, radius, directions, steps)
    _bitwise(oriented_ao_numba(*args, traversal=traversal), march_voxels_torch(*args, traversal=traversal))


def test_march_kernel_reads_contiguous_inputs_in_place_and_others_by_copy():
    from vsao_torch.kernels.march_cpu import as_read

    for dt in (torch.float32, torch.float64):
        t = torch.rand(2, 3, 5, 7, dtype=dt)
        assert as_read(t, "normals").dtype == t.numpy().dtype and \
            as_read(t, "normals").ctypes.data == t.data_ptr()
    # channels-last normals (a permuted view) are read through a contiguous copy: the same AO
    case = _random_case(5)
    nhwc = case[4].permute(0, 2, 3, 1).contiguous().permute(0, 3, 1, 2)
    assert not nhwc.is_contiguous()
    _bitwise(kernels.march(*case[:4], nhwc, *case[5:]), march_voxels_torch(*case))
    with pytest.raises(TypeError, match="depth"):
        as_read(torch.ones(1, 1, 2, 2, dtype=torch.int32), "depth")


def test_march_kernel_threads_and_jobs_change_no_bit():
    """One thread (a single job of every row) and all threads (interleaved row
    jobs on the pool) give the same bits; batches of many images too."""
    case = _random_case(6, B=2, H=31, W=23)
    was = torch.get_num_threads()
    try:
        outs = []
        for threads in sorted({1, os.cpu_count()}):
            torch.set_num_threads(threads)
            outs.append((kernels.march(*case), kernels.march(*case, traversal="dda")))
    finally:
        torch.set_num_threads(was)
    for steps, dda in outs[1:]:
        _bitwise(steps, outs[0][0])
        _bitwise(dda, outs[0][1])
    _bitwise(outs[0][0], march_voxels_torch(*case))


def test_march_kernels_compile_once_per_dtype_combination():
    """Shapes, batch sizes, thread counts and settings reuse one compiled
    version per combination of input and compute dtypes (each costs a
    compile on a cold cache)."""
    from vsao_torch.kernels import march_cpu

    for seed, (B, H, W) in enumerate([(1, 4, 5), (2, 13, 17)]):
        vox, near, far, depth, normals, K, radius, directions, steps = _random_case(seed, B=B, H=H, W=W)
        for dt in (torch.float32, torch.float64):
            args = (vox, near, far, depth.to(dt), normals.to(dt), K, radius, directions + seed, steps + seed)
            for traversal in ("steps", "dda"):
                march_cpu.oriented_ao_numba(*args, traversal=traversal)
    for kernel in (march_cpu._slope_radicand_rows, march_cpu._march_steps_rows, march_cpu._march_exact_rows):
        keys = [_dtypes_of(sig) for sig in kernel.signatures]
        assert len(keys) == len(set(keys)), kernel.signatures


def _dtypes_of(sig):
    """(depth, normals, output, walk) of a row kernel's signature: the pixels' inputs are its third
    argument (a ``march_cpu._Pixels``, fields H W z nrm ...), the output its last; the exact traversals'
    kernel compiles once per walk too (its fourth argument: ``_Voxels`` for the DDA, ``_Pyramid``)."""
    return sig[2].types[2], sig[2].types[3], sig[-1], getattr(sig[3], "instance_class", None)


def _columns_differ(a, b):
    return (a != b).any(1).float().mean().item()


@pytest.mark.parametrize("scene", ["open_plane", "sphere_on_plane", "torus_on_plane", "samurai_monastery",
                                   "duck_grazing", "terrain_scan"])
def test_raster_voxelizer_matches_embree(scene):
    """Scenes without touching solids: at most 0.5 % of pixel columns differ
    (float32 Embree against float64 depth at bin edges; measured 0 to 0.03 %)."""
    name, mesh, cams, radius = vs.scene_suite(96, 72, names=[scene])[0]
    gb = vs.render_gbuffer(mesh, cams)
    near, far, bins = fit_voxel_range(gb.depth, radius, 24)
    t = thickness_bins(0.5 * radius, near, far, bins)
    got = kernels.voxelize_mesh(mesh, cams, near, far, bins, solid=True, thickness_bins=t)
    want = voxelize_mesh_embree(mesh, cams, near, far, bins, solid=True, thickness_bins=t)
    assert got.shape == want.shape and got.dtype == torch.int32
    assert _columns_differ(got, want) <= 0.005


def test_raster_voxelizer_past_64_crossings_per_pixel():
    """40 slabs in a row: 80 crossings per pixel column (the kernel sorts
    lists past 64 its own way, and grows its buffers); both keep the nearest
    32 layers (voxelize_mesh's max_layers)."""
    import trimesh

    slabs = trimesh.util.concatenate([trimesh.creation.box((2, 2, 0.02), trimesh.transformations.translation_matrix(
        (0, 0, -1.0 - 0.05 * i))) for i in range(40)])
    cam = vs.Camera.from_fov(24, 18, 40, vs.look_at((0, 0, 1.0), (0, 0, -1)), znear=0.1, zfar=10)
    near, far, bins = torch.tensor([1.5], dtype=torch.float64), torch.tensor([4.5], dtype=torch.float64), 1024
    for solid in (True, False):
        got = kernels.voxelize_mesh(slabs, [cam], near, far, bins, solid=solid, thickness_bins=1)
        want = voxelize_mesh_embree(slabs, [cam], near, far, bins, solid=solid, thickness_bins=1)
        assert unpack_voxels(want).sum(1).max() >= 32  # 16 slabs kept, each resolved
        assert _columns_differ(got, want) <= 0.005


def test_mesh_layers_ao_with_raster_voxels_tracks_embree_voxels():
    """Touching solids (box, sphere and step on the floor of the demo scene):
    the voxels differ at coincident faces, where Embree's own choice depends on
    face order; the AO differs by under 0.005 on average."""
    mesh, cam = vs.demo_scene(96, 72)
    gb = vs.render_gbuffer(mesh, cam)
    p = vs.PRESETS["balanced"]
    near, far, bins = fit_voxel_range(gb.depth, 1.0, p.bins_per_radius)
    t = thickness_bins(p.thickness_per_radius, near, far, bins)
    args = dict(radius=1.0, preset="balanced", near=near, far=far)
    a = vs.voxel_ao(gb.depth, gb.normals, gb.K, voxels=kernels.voxelize_mesh(mesh, cam, near, far, bins, True, t),
                    **args)
    b = vs.voxel_ao(gb.depth, gb.normals, gb.K, voxels=voxelize_mesh_embree(mesh, cam, near, far, bins, True, thickness_bins=t), **args)
    fg = gb.depth > 0
    assert (a - b).abs()[fg].mean() < 0.005 and vs.ssim(a, b, fg) > 0.99
    assert torch.equal(vs.mesh_voxel_ao(mesh, cam, gb.depth, gb.normals, gb.K, 1.0, "balanced"), a)


def test_oracle_backend_is_selectable(tmp_path):
    """VSAO_KERNELS=torch runs the torch march: the same AO, bitwise."""
    import subprocess
    import sys

    code = ("import torch, vsao_torch as vs; from vsao_torch import kernels; assert kernels.BACKEND == 'torch'; "
            "g = torch.Generator().manual_seed(0); d = torch.rand(1, 1, 12, 16, generator=g) + 1; "
            "K = torch.tensor([[16.0, 0, 8], [0, 16.0, 6], [0, 0, 1]]); "
            f"torch.save(vs.voxel_ao(d, None, K, radius=0.5, preset='fast'), {str(tmp_path / 'a.pt')!r})")
    import os

    subprocess.run([sys.executable, "-c", code], check=True, env=dict(os.environ, VSAO_KERNELS="torch"), timeout=300)
    g = torch.Generator().manual_seed(0)
    d = torch.rand(1, 1, 12, 16, generator=g) + 1
    K = torch.tensor([[16.0, 0, 8], [0, 16.0, 6], [0, 0, 1]])
    assert torch.equal(torch.load(tmp_path / "a.pt"), vs.voxel_ao(d, None, K, radius=0.5, preset="fast"))
    assert math.isfinite(float(vs.voxel_ao(d, None, K, radius=0.5, preset="fast").sum()))


@pytest.mark.parametrize("traversal", ["steps", "dda", "pyramid"])
def test_march_kernel_is_bitwise_the_oracle_with_the_sensor_lift(traversal):
    """Sensor depth (methods.screen.sensor_inputs): the rays start at the lifted origin depths and the
    averaged normals, the voxels stay at the noisy depth; the kernels read the origins as their depth
    input, so they lift exactly as the oracle (a non-zero lift on every foreground pixel here)."""
    from vsao_torch.methods.screen import prepare, sensor_inputs
    from vsao_torch.testing import sensor_depth

    mesh, cam = vs.demo_scene(96, 72)
    gb = vs.render_gbuffer(mesh, cam)
    depth = sensor_depth(gb.depth, "kinect", seed=3)
    normals, K, radius = prepare(depth, None, gb.K, 1.0, "test")
    origin, normals = sensor_inputs(depth, normals, radius, 3.0)
    fg = depth > 0
    assert (origin[fg] < depth[fg]).all()  # lifted everywhere
    p = vs.PRESETS["balanced"]
    near, far, bins = fit_voxel_range(depth, radius, p.bins_per_radius)
    vox = pack_bins(depth_bins(depth, near, far, bins), bins, thickness_bins(0.5, near, far, bins))
    args = (vox, near, far, origin, normals, K, radius, p.directions, p.steps)
    _bitwise(kernels.march(*args, traversal=traversal), march_voxels_torch(*args, traversal=traversal))
