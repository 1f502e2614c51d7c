"""Range fitting for a whole batch (against torch.quantile, one image at a
time), the oriented presets' batch == one by one, the poster box count,
edge-aware blur and packing kernels bitwise against their torch oracles (any
thread count), and the bin indices and range fits done in pieces against the
formula done at once."""
import math

import pytest
import torch

import vsao_torch as vs
from vsao_torch import kernels
from vsao_torch.checks import foreground
from vsao_torch.methods.poster import box_counts, box_counts_torch
from vsao_torch.methods.screen import edge_aware_blur, edge_aware_blur_torch
from vsao_torch.methods.vsao import march_voxels
from vsao_torch.voxel import depth_bins, fit_depth_range, fit_voxel_range, pack_bins
from vsao_torch.voxel.grid import RANGE_QUANTILES, bins_for_span, foreground_quantiles
from vsao_torch.voxel.pack import pack_bins_torch

needs_numba = pytest.mark.skipif(kernels.BACKEND != "numba", reason="numba kernels not installed")


@pytest.fixture(scope="module")
def rendered():
    """Three suite scenes, all their views: (depth, normals, K, radius) per scene (one with no background)."""
    out = []
    for name, mesh, cams, radius in vs.scene_suite(96, 72):
        if name in ("box_on_plane", "room_corner", "thin_chair"):
            gb = vs.render_gbuffer(mesh, cams)
            out.append((gb.depth, gb.normals, gb.K.expand(gb.depth.shape[0], 3, 3), radius))
    return out


def _random_depth(seed, B=4, H=23, W=31, dtype=torch.float64):
    """Depths with a random share of background (0, NaN, inf, negative); image
    0 has none, image 1 one, image 2 two foreground pixels."""
    g = torch.Generator().manual_seed(seed)
    d = (torch.rand(B, 1, H, W, generator=g, dtype=torch.float64) ** 3 * 40 + 0.05).to(dtype)
    bg = torch.rand(B, 1, H, W, generator=g) < torch.rand(B, 1, 1, 1, generator=g)
    d[bg] = torch.tensor([0.0, float("nan"), float("inf"), -1.0], dtype=dtype)[
        torch.randint(0, 4, (int(bg.sum()),), generator=g)]
    d[0] = 0
    d[1] = float("nan")
    d[1, 0, 3, 4] = 2.5
    d[2] = -1
    d[2, 0, 0, 0], d[2, 0, -1, -1] = 1.25, 7.0
    return d


def _quantile_oracle(depth, q):
    """torch.quantile per image over its foreground (NaN where it has none)."""
    out = []
    for img in depth.double().flatten(1):
        fg = img[foreground(img)]
        qs = torch.tensor(q, dtype=torch.float64)
        out.append(torch.quantile(fg, qs) if fg.numel() else torch.full((len(q),), float("nan"), dtype=torch.float64))
    return torch.stack(out)


def _same(a, b):
    assert a.shape == b.shape and a.dtype == b.dtype
    assert torch.equal(torch.isnan(a), torch.isnan(b))
    ok = ~torch.isnan(a)
    assert torch.equal(a[ok], b[ok]), f"{int((a[ok] != b[ok]).sum())} of {int(ok.sum())} values differ"


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_foreground_quantiles_are_torch_quantile_per_image(seed, dtype):
    d = _random_depth(seed, dtype=dtype)
    q = (0.0, 0.001, 0.3, 0.5, 0.77, 0.999, 1.0)
    _same(foreground_quantiles(d, q), _quantile_oracle(d, q))


def test_foreground_quantiles_on_renders(rendered):
    for depth, _, _, _ in rendered:
        _same(foreground_quantiles(depth, RANGE_QUANTILES), _quantile_oracle(depth, RANGE_QUANTILES))


def test_foreground_quantiles_past_torch_quantiles_limit():
    """4097 x 4096 pixels (> 2^24, which torch.quantile refuses): all
    foreground, a shuffled ramp, so the order statistics are known exactly."""
    H, W = 4097, 4096
    N = H * W
    assert N > 2 ** 24
    srt = torch.arange(1, N + 1, dtype=torch.float64)  # the sorted foreground
    d = srt[torch.randperm(N, generator=torch.Generator().manual_seed(0))].view(1, 1, H, W)
    got = foreground_quantiles(d, RANGE_QUANTILES)[0]
    qs = torch.tensor(RANGE_QUANTILES, dtype=torch.float64)
    rank = qs * (N - 1)
    lo, hi = rank.long(), rank.ceil().long()
    assert torch.equal(got, torch.lerp(srt[lo], srt[hi], rank - lo))
    # Mostly background, foreground under the limit: torch.quantile itself is the oracle.
    d[0, 0, :2000] = 0
    _same(foreground_quantiles(d, RANGE_QUANTILES), _quantile_oracle(d, RANGE_QUANTILES))


def _fit_oracle(depth, radius, bins_per_radius):
    """The range fit as it was: per image, torch.quantile and Python floats."""
    near, far = [], []
    for row in _quantile_oracle(depth, RANGE_QUANTILES).tolist():
        if math.isnan(row[0]):
            near.append(1.0)
            far.append(2.0)
        else:
            near.append(max(row[0] - radius, row[0] * 1e-3))
            far.append(row[1] + radius)
    bins = [bins_for_span(f - n, radius, bins_per_radius) for n, f in zip(near, far)]
    return torch.tensor(near, dtype=torch.float64), torch.tensor(far, dtype=torch.float64), bins


@pytest.mark.parametrize("seed", [0, 3])
def test_fit_voxel_range_matches_the_per_image_fit(seed, rendered):
    cases = [(_random_depth(seed), 0.7, 24)] + [(d, r, 12) for d, _, _, r in rendered]
    for depth, radius, bpr in cases:
        near, far, bins = _fit_oracle(depth, radius, bpr)
        got_near, got_far, got_bins = fit_voxel_range(depth, radius, bpr, by_image=True)
        assert torch.equal(got_near, near) and torch.equal(got_far, far) and got_bins == bins
        assert fit_voxel_range(depth, radius, bpr)[2] == max(bins)


@pytest.mark.parametrize("preset,kw", [("fast", {}), ("balanced", {}), ("fast", {"bins": 64}),
                                       ("fast", {"thickness": math.inf, "blur": False})])
def test_oriented_batch_is_its_images_one_by_one(preset, kw, rendered):
    """Images of different fitted bin counts in one batch (3 scenes x 3 views)."""
    depth = torch.cat([d for d, _, _, _ in rendered])
    normals = torch.cat([n for _, n, _, _ in rendered])
    K = torch.cat([k for _, _, k, _ in rendered])
    radius = 0.5
    bins = fit_voxel_range(depth, radius, vs.PRESETS[preset].bins_per_radius, by_image=True)[2]
    assert len(set(bins)) > 1  # the case the grouping exists for
    batch = vs.voxel_ao(depth, normals, K, radius=radius, preset=preset, **kw)
    one = torch.cat([vs.voxel_ao(depth[b:b + 1], normals[b:b + 1], K[b:b + 1], radius=radius, preset=preset, **kw)
                     for b in range(depth.shape[0])])
    assert torch.equal(batch, one)


def test_mesh_layers_batch_is_its_views_one_by_one():
    """mesh_voxel_ao groups views by fitted bin count too: a dataset's view
    does not change with the views it is batched with."""
    name, mesh, cams, radius = next(s for s in vs.scene_suite(96, 72) if s[0] == "thin_chair")
    cams = cams + [vs.Camera.from_fov(96, 72, 20, c.cam_to_world, c.znear, c.zfar) for c in cams[:1]]  # a zoom
    gb = vs.render_gbuffer(mesh, cams)
    bins = fit_voxel_range(gb.depth, radius, vs.PRESETS["fast"].bins_per_radius, by_image=True)[2]
    assert len(set(bins)) > 1
    batch = vs.mesh_voxel_ao(mesh, cams, gb.depth, gb.normals, gb.K, radius, "fast")
    one = torch.cat([vs.mesh_voxel_ao(mesh, [c], gb.depth[b:b + 1], gb.normals[b:b + 1], gb.K[b:b + 1], radius,
                                      "fast") for b, c in enumerate(cams)])
    assert torch.equal(batch, one)


# ---------------------------------------------------------------- box counts

def _random_voxels(seed, B, NW, H, W, fg=0.7):
    g = torch.Generator().manual_seed(seed)
    vox = torch.randint(-2 ** 31, 2 ** 31, (B, NW, H, W), generator=g, dtype=torch.int64).to(torch.int32)
    k = torch.randint(0, NW * 32, (B, 1, H, W), generator=g)
    k[torch.rand(B, 1, H, W, generator=g) > fg] = -1
    return vox, k


def _same_counts(vox, k, window):
    got = box_counts(vox, k, window)
    want = box_counts_torch(vox, k, window)
    assert all(g.dtype == torch.int64 for g in got)
    assert torch.equal(got[0], want[0]) and torch.equal(got[1], want[1])


@needs_numba
@pytest.mark.parametrize("window", [(7, 33), (1, 1), (3, 65), (9, 5), (5, 97)])
@pytest.mark.parametrize("NW", [1, 4, 32])
def test_box_count_kernel_is_the_oracle_on_random_voxels(NW, window):
    vox, k = _random_voxels(NW, B=2, NW=NW, H=19, W=23)
    k[0, 0, 0, :] = 0  # bins before the first
    k[1, 0, -1, :] = NW * 32 - 1  # and past the last (the last bin repeats)
    _same_counts(vox, k, window)


@needs_numba
@pytest.mark.parametrize("shape", [(1, 1), (1, 9), (9, 1), (3, 2)])
def test_box_count_kernel_tiny_images_and_all_background(shape):
    vox, k = _random_voxels(5, B=2, NW=4, H=shape[0], W=shape[1])
    _same_counts(vox, k, (7, 33))
    _same_counts(vox, torch.full_like(k, -1), (7, 33))  # all background: zeros
    assert not box_counts(vox, torch.full_like(k, -1), (7, 33))[1].any()


@needs_numba
@pytest.mark.parametrize("window", [(7, 33), (1, 1), (9, 97), (31, 5)])
def test_box_count_kernel_slides_along_runs_of_one_bin(window):
    """Runs of equal bins along rows (the kernel slides its box along them), broken by background and by
    bin changes, at the image's edges, near the last bin (past it: the last bin repeats), box wider than the image."""
    g = torch.Generator().manual_seed(window[0])
    B, NW, H, W = 2, 4, 17, 29
    vox, _ = _random_voxels(window[1], B, NW, H, W)
    runs = torch.randint(-1, NW * 32, (B, 1, H, 6), generator=g)
    runs[0, 0, :4] = NW * 32 - 1
    k = runs.repeat_interleave(torch.tensor([1, 7, 3, 9, 4, 5]), dim=3)
    assert k.shape[-1] == W
    _same_counts(vox, k, window)


@needs_numba
def test_box_count_kernel_on_renders(rendered):
    for depth, _, _, _ in rendered:
        near, far = fit_depth_range(depth)
        k = depth_bins(depth, near, far, 128)
        vox = pack_bins(k, 128, None) | pack_bins(k, 128, 1)
        _same_counts(vox, k, (7, 33))


# ---------------------------------------------------------------------- blur

def _random_blur_case(seed, B=2, H=29, W=37, dtype=torch.float64):
    g = torch.Generator().manual_seed(seed)
    ao = torch.rand(B, 1, H, W, generator=g, dtype=torch.float64)
    depth = (torch.rand(B, 1, H, W, generator=g, dtype=torch.float64) * 0.6 + 2).to(dtype)
    normals = torch.nn.functional.normalize(torch.randn(B, 3, H, W, generator=g, dtype=torch.float64) +
                                            torch.tensor([0, 0, 2.0]).view(1, 3, 1, 1), dim=1).to(dtype)
    bg = torch.rand(B, 1, H, W, generator=g) < 0.25
    ao[bg] = float("nan")
    depth[bg] = 0
    return ao, depth, normals


def _same_blur(ao, depth, normals, radius):
    got = edge_aware_blur(ao, depth, normals, radius)
    _same(got, edge_aware_blur_torch(ao, depth, normals, radius))
    return got


@needs_numba
@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
@pytest.mark.parametrize("radius", [0.05, 0.6, 50.0])
def test_blur_kernel_is_the_oracle_on_random_inputs(radius, dtype):
    _same_blur(*_random_blur_case(int(radius * 100), dtype=dtype), radius)


@needs_numba
def test_blur_kernel_across_bands_and_images():
    """More pixels than one band of the kernel's pair buffer, bands crossing images."""
    from vsao_torch.kernels.blur_cpu import BAND_PIXELS

    ao, depth, normals = _random_blur_case(7, B=3, H=160, W=301)
    assert ao.numel() > 2 * BAND_PIXELS
    _same_blur(ao, depth, normals, 0.3)


@needs_numba
def test_blur_kernel_background_nans_and_edge_cases():
    ao, depth, normals = _random_blur_case(3)
    normals[:, :, :4] = float("nan")  # NaN normals (background and foreground) poison their taps, as in the oracle
    depth[0, 0, 5, 5] = float("nan")  # a NaN depth under a finite estimate
    ao[1, 0, 6, 6] = float("inf")  # inf is background too
    _same_blur(ao, depth, normals, 0.4)
    nan = torch.full_like(ao, float("nan"))
    assert torch.isnan(_same_blur(nan, depth, normals, 0.4)).all()  # all background
    one = _same_blur(torch.full((1, 1, 1, 1), 0.25, dtype=torch.float64), torch.full((1, 1, 1, 1), 2.0),
                     torch.tensor([0.0, 0, 1]).view(1, 3, 1, 1), 0.4)
    assert one.item() == 0.25  # one pixel: its own value
    line = _same_blur(ao[:1, :, 9:10], depth[:1, :, 9:10], normals[:1, :, 9:10], 0.4)  # one row
    assert line.shape == (1, 1, 1, ao.shape[-1])
    _same_blur(ao[:1, :, :, 9:10], depth[:1, :, :, 9:10], normals[:1, :, :, 9:10], 0.4)  # one column


@needs_numba
def test_blur_kernel_on_renders(rendered):
    for depth, normals, K, radius in rendered:
        p = vs.PRESETS["fast"]
        near, far, bins = fit_voxel_range(depth, radius, p.bins_per_radius)
        vox = pack_bins(depth_bins(depth, near, far, bins), bins, None)
        ao = march_voxels(vox, near, far, depth, normals, K, radius, p.directions, p.steps)
        got = _same_blur(ao, depth, normals, radius)
        fg = foreground(depth)
        assert torch.isnan(got[~fg]).all() and torch.isfinite(got[fg]).all()


def test_blur_oracle_batch_is_its_images_one_by_one():
    """No result depends on where a pixel falls in a tensor (torch's `** 8` would)."""
    ao, depth, normals = _random_blur_case(11, B=3, H=61, W=83)
    batch = edge_aware_blur_torch(ao, depth, normals, 0.3)
    for b in range(3):
        _same(batch[b:b + 1], edge_aware_blur_torch(ao[b:b + 1], depth[b:b + 1], normals[b:b + 1], 0.3))


@needs_numba
def test_blur_kernel_mixed_and_half_inputs():
    """Depth and normals of different dtypes (both widened), and float16 (widened exactly): still the oracle."""
    ao, depth, normals = _random_blur_case(5, dtype=torch.float32)
    _same_blur(ao, depth, normals.double(), 0.3)
    _same_blur(ao, depth.half(), normals.half(), 0.3)


# ------------------------------------------------------ threads and pieces

@needs_numba
def test_kernels_do_not_depend_on_the_thread_count():
    """The pool splits rows into blocks by thread count: one thread gives the same bits."""
    ao, depth, normals = _random_blur_case(9, B=2, H=61, W=47, dtype=torch.float32)
    vox, k = _random_voxels(9, B=2, NW=4, H=61, W=47)
    runs = []
    before = torch.get_num_threads()
    try:
        for threads in sorted({1, before}):
            torch.set_num_threads(threads)
            runs.append((kernels.edge_aware_blur(ao, depth, normals, 0.3), *kernels.box_counts(vox, k, (7, 33)),
                         kernels.pack_bins(k, 128, 3), kernels.pack_bins(k, 128, None)))
    finally:
        torch.set_num_threads(before)
    for a, b in zip(runs[0], runs[-1]):
        _same(a, b)


@pytest.mark.parametrize("bins", [32, 128, 384])
def test_per_image_thickness_is_the_xor_of_two_solid_columns(bins):
    """One pass with each image's own thickness == the solid column from k less the one from k + t (how
    the oriented presets packed before), for the kernel and the torch spec alike."""
    g = torch.Generator().manual_seed(bins)
    B, H, W = 4, 9, 13
    k = torch.randint(-1, bins, (B, 1, H, W), generator=g)
    k[0, 0, 0, :3] = torch.tensor([bins - 1, bins - 2, 0])
    t = torch.tensor([1, 5, bins - 3, 2 ** 40])
    solid = pack_bins(k, bins, None)
    tt = t.view(B, 1, 1, 1)
    want = solid ^ pack_bins(torch.where((k >= 0) & (k + tt < bins), k + tt, torch.full_like(k, -1)), bins, None)
    for pack in (pack_bins, pack_bins_torch):
        assert torch.equal(pack(k, bins, t), want)
        for b in range(B):  # and each image as it would be packed alone
            assert torch.equal(pack(k[b:b + 1], bins, int(t[b])), want[b:b + 1])
    with pytest.raises(ValueError, match="thickness"):
        pack_bins(k, bins, t.double())
    with pytest.raises(ValueError, match="thickness"):
        pack_bins(k, bins, t[:2])


def _depth_bins_oracle(depth, near, far, bins):
    """The bin formula as one float64 expression over the whole batch."""
    B = depth.shape[0]
    near = torch.as_tensor(near, dtype=torch.float64).reshape(-1).expand(B).reshape(B, 1, 1, 1)
    far = torch.as_tensor(far, dtype=torch.float64).reshape(-1).expand(B).reshape(B, 1, 1, 1)
    z = depth.double()
    inside = foreground(z) & (z >= near) & (z <= far)
    k = torch.floor((z - near) / (far - near) * bins).clamp(0, bins - 1)
    return torch.where(inside, k, torch.full_like(k, -1)).long()


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64, torch.float16])
def test_depth_bins_in_pieces_is_the_formula(dtype):
    """Images larger than a piece, pieces crossing rows, depths on bin boundaries, at near and far."""
    from vsao_torch.voxel.grid import DEPTH_BINS_PIECE

    B, H, W = 3, 97, 411
    assert B * H * W > 2 * DEPTH_BINS_PIECE
    d = _random_depth(4, B=B, H=H, W=W).clamp(max=60).to(dtype)
    near, far = torch.tensor([0.5, 1.0, 0.25], dtype=torch.float64), torch.tensor([30.0, 41.0, 8.0])
    d[0, 0, 0, :5] = torch.tensor([0.5, 30.0, 0.5 + 29.5 / 128 * 7, 0.49, 30.5], dtype=dtype)
    for bins in (32, 128):
        got = depth_bins(d, near, far, bins)
        assert got.dtype == torch.int64 and torch.equal(got, _depth_bins_oracle(d, near, far, bins))
    assert torch.equal(depth_bins(d, 0.5, 9.0, 64), _depth_bins_oracle(d, 0.5, 9.0, 64))


def test_depth_bins_checks_host_ranges():
    d = torch.ones(2, 1, 3, 3)
    for near, far in ((2.0, 1.0), (1.0, 1.0), (torch.tensor([0.5, 3.0]), torch.tensor([2.0, 3.0]))):
        with pytest.raises(ValueError, match="`near` < `far`"):
            depth_bins(d, near, far)


@pytest.mark.parametrize("dtype", [torch.float32, torch.float16])
def test_foreground_quantiles_across_topk_pieces(dtype):
    """Rows of several topk pieces (ties and background in all of them) against torch.quantile."""
    from vsao_torch.voxel.grid import TOPK_PIECE

    d = _random_depth(6, B=3, H=71, W=3 * TOPK_PIECE // 71 + 9, dtype=torch.float64)
    d = (d * 4).round() / 4  # ties across pieces
    d = d.to(dtype)
    assert d[0].numel() > 3 * TOPK_PIECE
    q = (0.0, 0.001, 0.01, 0.5, 0.999, 1.0)
    _same(foreground_quantiles(d, q), _quantile_oracle(d, q))


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64, torch.float16])
def test_fit_depth_range_is_the_float64_min_and_max(dtype):
    d = _random_depth(8, dtype=torch.float64).to(dtype)
    near, far = fit_depth_range(d)
    z = d.double().flatten(1)
    fg = foreground(z)
    want_near = torch.where(fg, z, torch.full_like(z, math.inf)).amin(1)
    want_far = torch.where(fg, z, torch.full_like(z, -math.inf)).amax(1)
    empty = ~fg.any(1)
    assert near.dtype == far.dtype == torch.float64
    assert torch.equal(near, torch.where(empty, torch.ones_like(near), want_near))
    assert torch.equal(far, torch.where(empty, 2 * torch.ones_like(far), want_far))
