"""Numerical stability at the extremes and input validation, over every operator."""
import math

import numpy as np
import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from vsao_torch import voxel_ao, voxelize_depth
from vsao_torch.methods.registry import METHODS, PEERS, Inputs
from vsao_torch.voxel import depth_bins, unpack_voxels

PRESETS = ["poster", "fast", "balanced", "accurate"]
# Every operator: the VSAO presets and the screen-space peers.
OPERATORS = PRESETS + list(PEERS)
K_DEFAULT = torch.tensor([[20.0, 0, 8], [0, 20.0, 6], [0, 0, 1]])
SPECIAL = [0.0, -1.0, float("nan"), float("inf"), -float("inf"), 1e-45, 1e-6, 1e7]


def _run(depth, preset, K=None, normals=None, radius=1.0, **kw):
    H, W = depth.shape[-2:]
    if K is None:
        K = torch.tensor([[max(W, 1) * 1.2, 0, W / 2], [0, max(W, 1) * 1.2, H / 2], [0, 0, 1]])
    if preset in PEERS:
        return METHODS[preset](Inputs(depth, normals, K), radius, **kw)
    return METHODS["vsao"](Inputs(depth, normals, K), radius, preset=preset, **kw)


def _check(ao, depth):
    assert ao.shape == depth.shape and ao.dtype == depth.dtype
    a = ao.float()
    assert torch.isfinite(a).all() and (a >= 0).all() and (a <= 1).all()
    bg = ~(torch.isfinite(depth) & (depth > 0))
    assert (a[bg] == 1).all()


depth_values = st.one_of(st.sampled_from(SPECIAL), st.floats(1e-3, 1e3, allow_nan=False))


@settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.integers(1, 5), st.integers(1, 6), st.lists(depth_values, min_size=36, max_size=36),
       st.sampled_from(OPERATORS))
def test_any_depth_map_gives_finite_ao_in_range(h, w, values, preset):
    depth = torch.tensor(values[: h * w], dtype=torch.float32).view(1, 1, h, w)
    _check(_run(depth, preset), depth)


@pytest.mark.parametrize("preset", OPERATORS)
@pytest.mark.parametrize("shape", [(1, 1), (1, 7), (7, 1), (3, 3)])
def test_tiny_images(preset, shape):
    depth = torch.full((1, 1, *shape), 2.0)
    _check(_run(depth, preset), depth)


@pytest.mark.parametrize("preset", OPERATORS)
def test_all_background_single_pixel_and_one_depth(preset):
    for depth in (torch.zeros(1, 1, 6, 8), torch.full((1, 1, 6, 8), float("nan"))):
        assert (_run(depth, preset) == 1).all()
    depth = torch.zeros(1, 1, 6, 8)
    depth[0, 0, 3, 4] = 1.5
    _check(_run(depth, preset), depth)
    _check(_run(torch.full((2, 1, 6, 8), 3.0), preset), torch.full((2, 1, 6, 8), 3.0))


@pytest.mark.parametrize("preset", OPERATORS)
@pytest.mark.parametrize("near,ratio", [(1e-6, 10.0), (1e-3, 1e7), (1.0, 1e7), (1e4, 2.0)])
def test_extreme_depth_ranges(preset, near, ratio):
    g = torch.Generator().manual_seed(0)
    depth = near * torch.exp(torch.rand(1, 1, 8, 10, generator=g, dtype=torch.float64) * math.log(ratio))
    _check(_run(depth, preset, radius=near), depth)


@pytest.mark.parametrize("preset", ["fast", "accurate"] + list(PEERS))
@pytest.mark.parametrize("radius", [0.0, 1e-9, 1e-4, 1e6])
def test_radius_extremes(preset, radius):
    # below a pixel's footprint, and far larger than the scene
    noise = torch.rand(1, 1, 8, 10, generator=torch.Generator().manual_seed(1)) + 1
    _check(_run(noise, preset, radius=radius), noise)
    ramp = (1 + 0.05 * torch.arange(10.0)).expand(1, 1, 8, 10).contiguous()  # a slanted plane
    ao = _run(ramp, preset, radius=radius)
    _check(ao, ramp)
    if radius < 1e-6:
        assert (ao == 1).all()  # a smooth surface has nothing within a billionth of a unit
    if radius == 0:
        assert (_run(noise, preset, radius=0.0) == 1).all()


@pytest.mark.parametrize("preset", ["fast", "balanced"] + list(PEERS))
def test_bad_normals_stay_finite(preset):
    depth = torch.rand(1, 1, 6, 8, generator=torch.Generator().manual_seed(2)) + 1
    for n in (torch.zeros(1, 3, 6, 8), torch.full((1, 3, 6, 8), float("nan")), torch.full((1, 3, 6, 8), 7.0),
              -torch.tensor([0, 0, 1.0]).view(1, 3, 1, 1).expand(1, 3, 6, 8),  # facing away
              torch.tensor([1.0, 0, 1e-4]).view(1, 3, 1, 1).expand(1, 3, 6, 8)):  # grazing
        _check(_run(depth, preset, normals=n.contiguous()), depth)


@pytest.mark.parametrize("preset", OPERATORS)
def test_dtypes_follow_input_and_agree_with_float32(preset):
    g = torch.Generator().manual_seed(3)
    d32 = torch.rand(1, 1, 10, 12, generator=g) * 2 + 1
    ref = _run(d32, preset)
    for dt, tol in ((torch.float64, 1e-6), (torch.float16, 0.12), (torch.bfloat16, 0.2)):
        out = _run(d32.to(dt), preset)
        assert out.dtype == dt
        _check(out, d32.to(dt))
        # half precision quantizes depth itself (bf16 keeps 8 bits), so bins move
        assert (out.float() - ref).abs().mean() < tol / 2 and (out.float() - ref).abs().max() <= 1


@pytest.mark.parametrize("preset", OPERATORS)
def test_layouts_and_batch(preset):
    g = torch.Generator().manual_seed(4)
    depth = torch.rand(3, 1, 9, 11, generator=g) + 1
    normals = torch.nn.functional.normalize(torch.rand(3, 3, 9, 11, generator=g) + torch.tensor(
        [0, 0, 1.0]).view(1, 3, 1, 1), dim=1)
    full = _run(depth, preset, normals=normals)
    for b in range(3):
        assert torch.equal(full[b:b + 1], _run(depth[b:b + 1], preset, normals=normals[b:b + 1]))
    assert torch.equal(_run(depth, preset, normals=normals), full)  # deterministic on CPU
    cl = normals.contiguous(memory_format=torch.channels_last)
    assert torch.equal(_run(depth.contiguous(memory_format=torch.channels_last), preset, normals=cl), full)
    wide = torch.rand(3, 1, 9, 22, generator=g) + 1
    nc = wide[..., ::2]  # non-contiguous view
    assert torch.equal(_run(nc, preset, normals=normals), _run(nc.contiguous(), preset, normals=normals))


@pytest.mark.parametrize("preset", ["fast"] + list(PEERS))
def test_batch_of_64(preset):
    depth = torch.rand(64, 1, 6, 7, generator=torch.Generator().manual_seed(5)) + 1
    out = _run(depth, preset)
    _check(out, depth)
    assert torch.equal(out[17:18], _run(depth[17:18], preset))


@pytest.mark.parametrize("bins", [32, 64, 128, 256, 1024])
def test_bins_and_bin_edges(bins):
    near, far = 1.0, 3.0
    edges = near + (far - near) * torch.arange(bins + 1, dtype=torch.float64) / bins
    depth = edges.view(1, 1, 1, -1)
    k = depth_bins(depth, near, far, bins).flatten()
    assert k[0] == 0 and k[-1] == bins - 1 and (k[1:-1] >= 0).all() and (k.diff() >= 0).all()
    dense = unpack_voxels(voxelize_depth(depth, near, far, bins))
    assert (dense.sum(1) == 1).all()
    v = voxelize_depth(torch.full((1, 1, 1, 1), far), near, far, bins)
    assert v[0, -1, 0, 0].item() == -2**31  # the last bin is bit 31 of the last word


@pytest.mark.parametrize("kw,msg", [
    (dict(depth=torch.ones(2, 8)), r"`depth` must have shape \(B, 1, H, W\)"),
    (dict(depth=torch.ones(1, 2, 4, 4)), r"`depth` must have shape"),
    (dict(depth=torch.ones(1, 1, 4, 4, dtype=torch.int32)), r"`depth` must be a float tensor"),
    (dict(depth=np.ones((1, 1, 4, 4))), r"`depth` must be a torch.Tensor"),
    (dict(K=torch.eye(4)), r"`K` must have shape \(3, 3\) or \(B, 3, 3\)"),
    (dict(K=torch.eye(3).expand(5, 3, 3)), r"`K` must have shape"),
    (dict(K=torch.eye(3, dtype=torch.int64)), r"`K` must be a float tensor"),
    (dict(normals=torch.ones(1, 3, 4, 5)), r"`normals` must have shape"),
    (dict(radius=-1.0), r"`radius`"),
    (dict(radius=float("nan")), r"`radius`"),
    (dict(bins=100), r"`bins` must be a positive multiple of 32"),
    (dict(preset="best"), r"`preset` must be one of"),
    (dict(near=2.0, far=1.0), r"`near` < `far`"),
    (dict(directions=0), r"`directions`"),
])
def test_validation_names_argument(kw, msg):
    args = dict(depth=torch.ones(1, 1, 4, 4), normals=None, K=torch.eye(3), radius=1.0, preset="fast") | kw
    depth = args.pop("depth")
    with pytest.raises((ValueError, TypeError), match=msg):
        voxel_ao(depth, args.pop("normals"), args.pop("K"), **args)


@pytest.mark.parametrize("name", list(PEERS))
@pytest.mark.parametrize("kw,msg", [
    (dict(depth=torch.ones(2, 8)), r"`depth` must have shape \(B, 1, H, W\)"),
    (dict(depth=torch.ones(1, 1, 4, 4, dtype=torch.int32)), r"`depth` must be a float tensor"),
    (dict(K=None), r"needs `K`"),
    (dict(K=torch.eye(4)), r"`K` must have shape"),
    (dict(normals=torch.ones(1, 3, 4, 5)), r"`normals` must have shape"),
    (dict(radius=-1.0), r"`radius`"),
    (dict(radius=float("inf")), r"`radius`"),
    (dict(radius="1"), r"`radius`"),
])
def test_peer_validation_names_argument(name, kw, msg):
    args = dict(depth=torch.ones(1, 1, 4, 4), normals=None, K=torch.eye(3), radius=1.0) | kw
    depth = args.pop("depth")
    with pytest.raises((ValueError, TypeError), match=msg):
        PEERS[name](depth, args.pop("normals"), args.pop("K"), **args)


@pytest.mark.parametrize("name,kw,msg", [
    ("ssao", dict(samples=0), "`samples`"), ("hbao", dict(directions=0), "`directions`"),
    ("gtao", dict(steps=-1), "`steps`"), ("gtao", dict(falloff=2.0), "`falloff`"),
    ("vbao", dict(directions=1.5), "`directions`"), ("vbao", dict(thickness=-1.0), "`thickness`"),
])
def test_peer_sample_counts_validated(name, kw, msg):
    with pytest.raises(ValueError, match=msg):
        PEERS[name](torch.ones(1, 1, 4, 4), None, torch.eye(3), radius=1.0, **kw)


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")
def test_device_mismatch_and_cuda_agreement():
    depth = torch.rand(1, 1, 8, 8) + 1
    with pytest.raises(ValueError, match="`K` is on"):
        voxel_ao(depth, None, torch.eye(3).cuda(), radius=1.0, preset="fast")
    for preset in OPERATORS:
        cpu = _run(depth, preset, K=K_DEFAULT)
        gpu = _run(depth.cuda(), preset, K=K_DEFAULT.cuda()).cpu()
        assert (cpu - gpu).abs().max() < 1e-5


def _floor_scene(extra=()):
    import trimesh

    parts = [trimesh.creation.box((20, 0.1, 20), trimesh.transformations.translation_matrix((0, -0.05, 0))),
             trimesh.creation.box((20, 3, 0.1), trimesh.transformations.translation_matrix((0, 1.5, -1.0)))]
    return trimesh.util.concatenate(parts + [trimesh.creation.box(e, trimesh.transformations.translation_matrix(c))
                                             for e, c in extra])


def test_adding_geometry_never_raises_accessibility():
    from vsao_torch import Camera, look_at, mesh_voxel_ao, reference_ao, render_gbuffer

    cam = Camera.from_fov(32, 24, 50, look_at((0, 1.2, 2.5), (0, 0.2, -0.5)))
    base = _floor_scene()
    # a box behind the camera (off screen) and one behind the wall (hidden)
    more = _floor_scene([((1, 1, 1), (0, 0.5, 3.2)), ((1, 1, 1), (0, 0.5, -1.8))])
    r0, r1 = reference_ao(base, cam, 3.0, spp=64, seed=3), reference_ao(more, cam, 3.0, spp=64, seed=3)
    assert torch.equal(r0.depth, r1.depth)  # the same visible surfaces
    assert (r1.ao <= r0.ao).all() and (r1.ao < r0.ao).any()
    g0, g1 = render_gbuffer(base, cam), render_gbuffer(more, cam)
    assert torch.equal(g0.depth, g1.depth)
    for preset in ("fast", "accurate"):
        a0 = mesh_voxel_ao(base, cam, g0.depth, g0.normals, g0.K, 3.0, preset)
        a1 = mesh_voxel_ao(more, cam, g1.depth, g1.normals, g1.K, 3.0, preset)
        assert (a1 <= a0 + 1e-6).all()


@settings(max_examples=40, deadline=None)
@given(st.lists(depth_values, min_size=12, max_size=12), st.sampled_from([32, 64, 1024]),
       st.sampled_from([1, 5, None]))
def test_voxelizer_on_any_depth(values, bins, thickness):
    depth = torch.tensor(values, dtype=torch.float64).view(1, 1, 3, 4)
    v = voxelize_depth(depth, 1e-3, 1e3, bins, thickness=thickness)
    dense = unpack_voxels(v)
    k = depth_bins(depth, 1e-3, 1e3, bins)
    assert ((dense.sum(1, keepdim=True) > 0) == (k >= 0)).all()  # background and out-of-range: no bits
    first = torch.where(dense.any(1, keepdim=True), dense.float().argmax(1, keepdim=True), torch.full_like(k, -1))
    assert torch.equal(first, k)  # the first set bin is the pixel's own


@settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(st.tuples(st.floats(0.05, 2.0), st.floats(-2, 2), st.floats(-2, 2)), min_size=1, max_size=4),
       st.floats(0.01, 50.0), st.sampled_from([1, 4, 16]), st.integers(0, 10))
def test_reference_on_random_box_scenes(boxes, radius, spp, seed):
    import trimesh

    from vsao_torch import Camera, look_at, reference_ao

    parts = [trimesh.creation.box((6, 0.1, 6))] + [
        trimesh.creation.box((s, s, s), trimesh.transformations.translation_matrix((x, s / 2, z))) for s, x, z in boxes]
    cam = Camera.from_fov(12, 9, 60, look_at((3.0, 3.0, 4.0), (0, 0, 0)))
    r = reference_ao(trimesh.util.concatenate(parts), cam, radius, spp=spp, seed=seed)
    assert torch.isfinite(r.ao).all() and (r.ao >= 0).all() and (r.ao <= 1).all()
    assert torch.isfinite(r.stderr).all() and (r.stderr >= 0).all()
    bg = r.depth <= 0
    assert (r.ao[bg] == 1).all() and (r.stderr[bg] == 0).all()
