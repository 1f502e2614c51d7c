"""The differentiable VSAO (vsao_torch.methods.soft): its gradient is the
exact gradient of its forward, the forward tends to the hard march as the
softness shrinks, straight-through keeps the hard forward bit for bit, and
the gradient is finite (and 0 where nothing depends on an input) at the
extremes."""
import dataclasses
import math
import os

import pytest
import torch

import vsao_torch as vs
from vsao_torch.checks import foreground
from vsao_torch.methods import voxel_ao
from vsao_torch.methods.screen import pixel_frame, ray_lift
from vsao_torch.methods.presets import get_preset
from vsao_torch.methods.soft import KEPT_BYTES_PER_PIXEL, KEPT_BYTES_PER_RUN, RUN_PIECE, column_runs, \
    soft_oriented_ao
from vsao_torch.voxel import as_int32_bits, depth_bins, fit_voxel_range, thickness_bins, unpack_voxels


def _bumpy(H=6, W=7, dtype=torch.float64, seed=0):
    """A tilted floor with a raised block (it occludes its neighbours) and two
    background pixels (NaN and negative: a perturbation keeps them background),
    generic normals facing the camera, and intrinsics with a pixel ~ R / 3."""
    g = torch.Generator().manual_seed(seed)
    i = torch.arange(H, dtype=torch.float64)[:, None]
    j = torch.arange(W, dtype=torch.float64)[None]
    depth = 3.0 + 0.15 * i + 0.05 * j + 0.02 * torch.rand(H, W, generator=g, dtype=torch.float64)
    depth[2:4, 2:4] -= 0.6
    depth[0, 0], depth[-1, -1] = float("nan"), -1.0
    normals = torch.tensor([0.1, 0.5, 1.0], dtype=torch.float64)[:, None, None] + \
        0.3 * torch.randn(3, H, W, generator=g, dtype=torch.float64)
    normals = normals / normals.norm(dim=0, keepdim=True)
    K = torch.tensor([[8.0, 0, W / 2], [0, 8.0, H / 2], [0, 0, 1]], dtype=torch.float64)
    return depth[None, None].to(dtype), normals[None].to(dtype), K


#: Few rays and steps, a fixed voxel range (the fitted one would move with
#: the perturbed depth) and a softness well above the perturbation.
# sensor_bias=0: _bumpy's jittered floor measures as sensor noise, and the noise estimate (a median) is a
# statistic of the input held fixed, as the voxel range is here (near, far): gradcheck would see it move.
# thickness_per_extent=None: the extent model's map (run lengths, voxel.thickness) is piecewise constant in
# the depth and held fixed by the soft march likewise; finite differences across its jumps are no gradient.
SMALL = dict(radius=1.0, preset="fast", directions=3, steps=4, near=1.5, far=5.0, bins=32, differentiable="soft",
             sensor_bias=0, thickness_per_extent=None)


@pytest.fixture(scope="module")
def render():
    mesh, cam = vs.demo_scene(48, 36)
    return vs.render_gbuffer(mesh, cam)


@pytest.mark.parametrize("blur", [False, True])
def test_gradcheck_depth_and_normals_float64(blur):
    depth, normals, K = _bumpy()
    depth.requires_grad_(True)
    normals.requires_grad_(True)
    assert torch.autograd.gradcheck(lambda d, n: voxel_ao(d, n, K, softness=0.2, blur=blur, **SMALL),
                                    (depth, normals), eps=1e-6, atol=1e-6, rtol=1e-4)


def test_soft_forward_tends_to_the_hard_march_as_softness_shrinks(render):
    """Mean |soft - hard| over the foreground falls with the softness; what
    is left at s -> 0 is the hard march's quantisation (interval ends move by
    up to a bin), so it falls with the bin depth: measured 0.0027 at 384
    bins (balanced's own here) and 0.0017 at 768 for s = 0.0003 R (the
    extent model's per-pixel thickness rounds to bins too; 0.0031 and 0.0015
    with 0.1's slab)."""
    fg = foreground(render.depth)
    args = (render.depth, render.normals, render.K)

    def error(softness, bins):
        hard = voxel_ao(*args, radius=1.0, preset="balanced", blur=False, bins=bins)
        soft = voxel_ao(*args, radius=1.0, preset="balanced", blur=False, bins=bins, differentiable="soft",
                        softness=softness)
        return float((soft - hard).abs()[fg].mean())

    errors = [error(s, 384) for s in (0.1, 0.03, 0.01, 0.003, 0.0003)]
    assert all(a > b for a, b in zip(errors, errors[1:])), errors
    assert errors[-1] < 0.004, errors
    finer = error(0.0003, 768)
    assert finer < 0.002 and finer < 0.7 * errors[-1], (finer, errors)


def test_an_open_plane_does_not_darken_itself():
    """The extra SOFT_LIFT * s origin lift: a plane facing the camera, which
    the hard march sees as open (1), stays above 0.99 at the default
    softness (0.77 measured without the extra lift)."""
    K = torch.tensor([[30.0, 0, 16], [0, 30.0, 12], [0, 0, 1]])
    depth = torch.full((1, 1, 24, 32), 4.0)
    normals = torch.tensor([0.0, 0.0, 1.0]).view(1, 3, 1, 1).expand(1, 3, 24, 32)
    hard = voxel_ao(depth, normals, K, radius=1.0, preset="balanced")
    soft = voxel_ao(depth, normals, K, radius=1.0, preset="balanced", differentiable="soft")
    assert (hard == 1).all() and soft.min() > 0.99


def test_straight_through_is_the_hard_forward_with_the_soft_gradient(render):
    args = dict(radius=1.0, preset="balanced", softness=0.05)
    hard = voxel_ao(render.depth, render.normals, render.K, radius=1.0, preset="balanced")
    grads = []
    for mode in ("straight_through", "soft"):
        d = render.depth.clone().requires_grad_(True)
        n = render.normals.clone().requires_grad_(True)
        out = voxel_ao(d, n, render.K, differentiable=mode, **args)
        if mode == "straight_through":
            assert out.dtype == hard.dtype and torch.equal(out, hard)  # bit for bit
        (out * torch.linspace(0, 1, out.numel()).view_as(out)).sum().backward()
        grads.append((d.grad, n.grad))
    (dg_st, ng_st), (dg_soft, ng_soft) = grads
    assert dg_st.abs().sum() > 0 and ng_st.abs().sum() > 0
    assert torch.equal(dg_st, dg_soft) and torch.equal(ng_st, ng_soft)


def test_gradient_is_finite_and_zero_on_background():
    depth, normals, K = _bumpy(12, 14, dtype=torch.float32)
    depth[0, 0, 5, :3] = 0.0
    depth[0, 0, 6, :3] = float("inf")
    depth.requires_grad_(True)
    normals.requires_grad_(True)
    ao = voxel_ao(depth, normals, K, radius=1.0, preset="fast", differentiable="soft")
    ao.sum().backward()
    bg = ~foreground(depth.detach())
    assert torch.isfinite(depth.grad).all() and torch.isfinite(normals.grad).all()
    assert (depth.grad[bg] == 0).all() and (normals.grad.permute(1, 0, 2, 3)[:, bg[:, 0]] == 0).all()
    assert (ao.detach()[bg] == 1).all() and depth.grad[~bg].abs().sum() > 0


@pytest.mark.parametrize("voxels", ["depth only", "mesh layers"])
@pytest.mark.parametrize("case", ["all_background", "radius_0"])
def test_degenerate_inputs_still_backward_with_zero_gradient(case, voxels):
    depth, normals, K = _bumpy()
    layers = dict(voxels=_layered(depth), near=1.5, far=5.0) if voxels == "mesh layers" else {}
    radius = 1.0
    if case == "all_background":
        depth = torch.full_like(depth, float("nan"))
    else:
        radius = 0.0
    depth.requires_grad_(True)
    normals.requires_grad_(True)
    for mode in ("soft", "straight_through"):
        ao = voxel_ao(depth, normals, K, radius=radius, preset="balanced", differentiable=mode, **layers)
        assert (ao == 1).all()
        ao.sum().backward()
        assert (depth.grad == 0).all() and (normals.grad == 0).all()


@pytest.mark.parametrize("radius", [1e-4, 1e3])
def test_tiny_and_huge_radii_give_finite_gradients(radius):
    depth, normals, K = _bumpy(dtype=torch.float32)
    depth.requires_grad_(True)
    normals.requires_grad_(True)
    ao = voxel_ao(depth, normals, K, radius=radius, preset="balanced", differentiable="soft")
    ao.sum().backward()
    assert torch.isfinite(ao).all() and torch.isfinite(depth.grad).all() and torch.isfinite(normals.grad).all()


def test_depths_on_bin_edges_and_axis_normals_give_finite_gradients():
    """Depths exactly on bin edges (where the hard march's bins jump) and
    normals exactly along the view axis (where ray_lift's |n_xy| has an
    infinite derivative) are ordinary points of the soft march."""
    depth, normals, K = _bumpy(dtype=torch.float32)
    near, far, bins = 1.5, 5.0, 32
    edge = (far - near) / bins
    depth = (near + torch.round((depth - near) / edge) * edge).float()
    normals[:, :, ::2] = torch.tensor([0.0, 0.0, 1.0])[:, None]
    depth.requires_grad_(True)
    normals.requires_grad_(True)
    ao = voxel_ao(depth, normals, K, radius=1.0, preset="fast", near=near, far=far, bins=bins,
                  differentiable="straight_through")
    ao.sum().backward()
    assert torch.isfinite(depth.grad).all() and torch.isfinite(normals.grad).all()
    assert depth.grad.abs().sum() > 0


def test_ray_lift_has_a_finite_gradient_and_the_plain_formulas_values():
    depth, normals, K = _bumpy(9, 11)
    normals[:, :, 4] = torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64)[:, None]
    normals.requires_grad_(True)
    idx = foreground(depth).reshape(-1).nonzero().squeeze(1)
    f = pixel_frame(idx, 9, 11, depth, normals, K[None])
    bin_size = torch.full_like(f.z, 0.1)
    lift = ray_lift(f, bin_size, 1.0, 8, 16)
    # the formula as written plainly (sqrt's gradient is infinite at n_xy = 0)
    n = f.n.detach()
    n_xy = (1 - n[:, 2] ** 2).clamp(min=0).sqrt()
    rz, cos_view = f.z / f.x.norm(dim=1), (n * f.view).sum(1)
    mu = math.sqrt(0.5 / 8)
    plain = (1.05 * bin_size * cos_view / rz + 0.71 * (f.z / f.fx) * n_xy
             + (0.5 * (mu * n[:, 2] + math.sqrt(1 - mu * mu) * n_xy) * cos_view / rz - mu).clamp(min=0) * (1.0 / 16))
    assert torch.equal(lift.detach(), plain.detach())
    lift.sum().backward()
    assert torch.isfinite(normals.grad).all()


@pytest.mark.parametrize("dtype", [torch.float16, torch.bfloat16])
def test_half_inputs_are_widened_and_get_gradients_in_their_dtype(dtype):
    depth64, normals64, K = _bumpy(dtype=torch.float64)
    depth, normals = depth64.to(dtype).requires_grad_(True), normals64.to(dtype).requires_grad_(True)
    ao = voxel_ao(depth, normals, K, radius=1.0, preset="fast", differentiable="soft")
    assert ao.dtype == dtype
    ao.float().sum().backward()
    assert depth.grad.dtype == dtype and torch.isfinite(depth.grad).all() and torch.isfinite(normals.grad).all()
    # the same march as of the widened values
    wide = voxel_ao(depth.detach().double(), normals.detach().double(), K, radius=1.0, preset="fast",
                    differentiable="soft")
    assert torch.equal(ao, wide.to(dtype))


def test_a_real_render_end_to_end_and_its_gradient_descends(render):
    """Normals estimated from depth (kornia), balanced, blurred: a small step
    against the gradient of an AO loss lowers that loss."""
    target = torch.full_like(render.depth, 0.9)
    fg = foreground(render.depth)

    def loss(depth):
        ao = vs.VoxelAO("balanced", radius=1.0, differentiable="soft")(depth, None, render.K)
        return ((ao - target)[fg] ** 2).mean()

    d = render.depth.clone().requires_grad_(True)
    before = loss(d)
    before.backward()
    assert torch.isfinite(d.grad).all() and d.grad[fg].abs().sum() > 0
    step = 1e-3 / d.grad.abs().max()
    with torch.no_grad():
        after = loss(d - step * d.grad)
    assert after < before


def test_kept_graph_does_not_grow_with_rays_and_steps(render):
    """Chunks are checkpointed: what autograd keeps (the distinct storages it
    saves, checkpoint inputs included) is a few per-pixel images, the same
    for 2 x 2 and 8 x 32 rays x steps, within KEPT_BYTES_PER_PIXEL."""
    def saved_bytes(directions, steps):
        storages = {}

        def pack(t):
            storages[t.untyped_storage().data_ptr()] = t.untyped_storage().nbytes()
            return t

        d = render.depth.clone().requires_grad_(True)
        with torch.autograd.graph.saved_tensors_hooks(pack, lambda t: t):
            voxel_ao(d, render.normals, render.K, radius=1.0, preset="balanced", directions=directions, steps=steps,
                     differentiable="soft")
        return sum(storages.values())

    small, large = saved_bytes(2, 2), saved_bytes(8, 32)
    assert small == large and large <= KEPT_BYTES_PER_PIXEL * render.depth.numel(), (small, large)


@pytest.mark.skipif(os.environ.get("VSAO_COMPILE_TESTS") != "1",
                    reason="compiling the soft march with inductor took 202 s on 2 CPU cores; VSAO_COMPILE_TESTS=1 runs it")
def test_soft_path_under_torch_compile(render):
    def ao(d, n):
        return voxel_ao(d, n, render.K, radius=1.0, preset="fast", near=1.0, far=20.0, bins=256, differentiable="soft")

    d, n = render.depth[..., :18, :24].clone(), render.normals[..., :18, :24].clone()
    grads = []
    for fn in (ao, torch.compile(ao)):
        di = d.clone().requires_grad_(True)
        out = fn(di, n)
        out.sum().backward()
        grads.append((out.detach(), di.grad))
    (a, ga), (b, gb) = grads
    assert torch.allclose(a, b, atol=1e-6) and torch.allclose(ga, gb, atol=1e-6)


def test_refusals():
    depth, normals, K = _bumpy()
    with pytest.raises(ValueError, match="oriented preset"), pytest.warns(DeprecationWarning, match="poster_ao"):
        voxel_ao(depth, preset="poster", differentiable="soft")
    with pytest.raises(ValueError, match="needs `K`"):
        voxel_ao(depth, differentiable="soft")
    with pytest.raises(ValueError, match="softness"):
        voxel_ao(depth, normals, K, radius=1.0, preset="fast", softness=0.1)
    for bad in (0.0, -1.0, math.inf):
        with pytest.raises(ValueError, match="softness"):
            voxel_ao(depth, normals, K, radius=1.0, preset="fast", differentiable="soft", softness=bad)
    for bad in ("hard", 1):
        with pytest.raises(ValueError, match="differentiable"):
            voxel_ao(depth, normals, K, radius=1.0, preset="fast", differentiable=bad)


def test_gradcheck_thickness_tensor_float64():
    """A one-element thickness tensor gets the exact gradient (fitting T)."""
    depth, normals, K = _bumpy()
    cfg = dataclasses.replace(get_preset("fast"), directions=3, steps=4, blur=False)
    T = torch.tensor(0.4, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(
        lambda t: soft_oriented_ao(depth, normals, K, radius=1.0, near=1.5, far=5.0,
                                   config=dataclasses.replace(cfg, bins=32, thickness=t, softness=0.2)),
        (T,), eps=1e-6, atol=1e-6, rtol=1e-4)
    with pytest.raises(ValueError, match="thickness"):
        soft_oriented_ao(depth, normals, K, radius=1.0, config=dataclasses.replace(cfg, thickness=torch.tensor(-0.1)))


# Mesh-layer voxels: the soft march over each column's runs of set bins.


def _pack(bits):
    """Dense (B, NB, H, W) bool -> packed (B, NB / 32, H, W) int32 (the inverse of unpack_voxels)."""
    B, NB, H, W = bits.shape
    weights = torch.tensor([1 << b for b in range(32)], dtype=torch.int64).view(1, 1, 32, 1, 1)
    words = (bits.view(B, NB // 32, 32, H, W).long() * weights).sum(2)
    return as_int32_bits(words)


def _layered(depth, near=1.5, far=5.0, bins=32, hidden=True):
    """Hand-built mesh-layer voxels for _bumpy's depth: each foreground
    pixel's run from its own bin 3 bins deep; with ``hidden``, also a second
    run behind (bins k + 6 .. k + 8) in every other column, a thin layer in
    front (k - 5) in some, and a run in the background pixels' columns (a
    mesh there, unseen)."""
    B, _, H, W = depth.shape
    k = depth_bins(depth, near, far, bins)[:, 0]  # (B, H, W)
    b = torch.arange(bins).view(1, bins, 1, 1)
    kk = k[:, None]
    own = (kk >= 0) & (b >= kk) & (b <= kk + 2)
    j = torch.arange(W).view(1, 1, 1, W)
    i = torch.arange(H).view(1, 1, H, 1)
    behind = (kk >= 0) & ((i + j) % 2 == 0) & (b >= kk + 6) & (b <= kk + 8)
    front = (kk >= 5) & (j % 3 == 0) & (b == kk - 5)
    unseen = (kk < 0) & (b >= 12) & (b <= 20)
    return _pack(own | behind | front | unseen if hidden else own)


LAYERED = dict(SMALL, bins=None)


def test_column_runs_rebuild_the_voxels_and_merge_past_the_cap():
    g = torch.Generator().manual_seed(1)
    bits = torch.rand(2, 64, 5, 6, generator=g) < 0.4
    bits[0, :, 0, 0] = torch.arange(64) % 3 == 0  # 22 runs in one column
    vox = _pack(bits)
    assert torch.equal(unpack_voxels(vox), bits)
    dense = bits.permute(0, 2, 3, 1).reshape(-1, 64)
    for cap in (32, 16):
        runs = column_runs(vox, cap).long()
        b = torch.arange(64)
        first, last = runs[..., 0:1], runs[..., 1:2]
        cover = ((b >= first) & (b <= last) & (first >= 0))  # (P, R, 64)
        if cap == 32:  # every run kept: they tile the set bins, disjoint, nearest first
            assert runs.shape[1] == 22 and torch.equal(cover.any(1), dense) and (cover.sum(1) <= 1).all()
            assert (first[:, 1:] > last[:, :-1]).logical_or(first[:, 1:] < 0).all()
        else:  # 16 slots: the first 15 runs, then one from the 16th's start to the last's end
            col = runs[0]
            assert runs.shape[1] == 16 and col[:15].tolist() == [[3 * r, 3 * r] for r in range(15)]
            assert col[15].tolist() == [45, 63]
            count = (dense & ~torch.nn.functional.pad(dense, (1, 0))[:, :-1]).sum(1)
            fits = count <= 16
            assert fits.sum() > 10 and torch.equal(cover.any(1)[fits], dense[fits])
            assert (cover.any(1) >= dense).all()  # merged: more set, never less
    big = torch.rand(1, 32, 190, 180, generator=g) < 0.5  # more pixels than one RUN_PIECE
    assert big[0, 0].numel() > RUN_PIECE
    runs = column_runs(_pack(big), 32).long()
    cover = (torch.arange(32) >= runs[..., 0:1]) & (torch.arange(32) <= runs[..., 1:2]) & (runs[..., 0:1] >= 0)
    assert torch.equal(cover.any(1), big.permute(0, 2, 3, 1).reshape(-1, 32))
    empty = column_runs(torch.zeros(1, 2, 3, 4, dtype=torch.int32))
    assert empty.shape == (12, 1, 2) and (empty == -1).all()


def test_gradcheck_with_mesh_layer_voxels_float64():
    """Two or three runs in many columns, a run in background columns: the
    gradient is exact (depth and normals). Unblurred: the blur is the
    depth-only path's, gradchecked above."""
    depth, normals, K = _bumpy()
    vox = _layered(depth)
    runs = column_runs(vox)
    assert runs.shape[1] == 3 and ((runs[..., 0] >= 0).sum(1) >= 2).sum() > 10
    depth.requires_grad_(True)
    normals.requires_grad_(True)
    assert torch.autograd.gradcheck(lambda d, n: voxel_ao(d, n, K, voxels=vox, softness=0.2, blur=False, **LAYERED),
                                    (depth, normals), eps=1e-6, atol=1e-6, rtol=1e-4)


def test_hidden_layers_only_darken_soft_and_hard_alike():
    """More runs, more occlusion: each run multiplies a ray's visibility by a
    factor <= 1, so adding the hidden layers never brightens the unblurred
    soft AO, and at s = 0.001 R darkens it as much as the hard AO on average
    (mean over the foreground 0.167 soft, 0.175 hard, measured)."""
    depth, normals, K = _bumpy(dtype=torch.float64)
    fg = foreground(depth)
    kw = dict(LAYERED, softness=0.001, blur=False)
    hard_kw = {k: v for k, v in kw.items() if k not in ("differentiable", "softness")}
    ao = {hidden: (voxel_ao(depth, normals, K, voxels=_layered(depth, hidden=hidden), **kw),
                   voxel_ao(depth, normals, K, voxels=_layered(depth, hidden=hidden), **hard_kw))
          for hidden in (False, True)}
    (soft_own, hard_own), (soft_all, hard_all) = ao[False], ao[True]
    assert (soft_all <= soft_own).all() and (hard_all <= hard_own).all()
    soft_dark, hard_dark = float((soft_own - soft_all)[fg].mean()), float((hard_own - hard_all)[fg].mean())
    assert hard_dark > 0.1 and abs(soft_dark - hard_dark) < 0.02, (soft_dark, hard_dark)


@pytest.fixture(scope="module")
def mesh_render():
    """The demo mesh at 48 x 36, its render and its mesh-layer voxels as
    mesh_voxel_ao makes them for balanced (384 bins; columns with 2 runs)."""
    mesh, cam = vs.demo_scene(48, 36)
    gb = vs.render_gbuffer(mesh, cam)
    cfg = get_preset("balanced")
    near, far, bins = fit_voxel_range(gb.depth, 1.0, cfg.bins_per_radius)
    t_bins = thickness_bins(cfg.thickness_per_radius * 1.0, near, far, bins)
    vox = vs.kernels.voxelize_mesh(mesh, [cam], near, far, bins, solid=True, thickness_bins=t_bins)
    return mesh, cam, gb, vox, near, far


def test_soft_mesh_layers_tend_to_the_hard_mesh_layer_march(mesh_render):
    """Mean |soft - hard| over the foreground falls with the softness. What
    is left is the visible runs' starts (d_c, not its bin's near edge):
    measured 0.0035 at s = 0.0003 R (depth-only: 0.0031). With every depth
    moved onto its bin's near edge (1e-6 bin behind it) that is gone and the
    soft forward tends to the hard one itself: 0.0043, 0.00055 at 0.003 R,
    0.0003 R (max: one ray of a pixel, 1/8)."""
    _, _, gb, vox, near, far = mesh_render
    fg = foreground(gb.depth)
    kw = dict(radius=1.0, preset="balanced", blur=False, voxels=vox, near=near, far=far)
    size = (far - near) / (vox.shape[1] * 32)
    on_edge = near + (torch.floor((gb.depth.double() - near) / size) + 1e-6) * size
    on_edge = torch.where(fg, on_edge, gb.depth.double())  # float64: float32 would round off the 1e-6 bin

    def errors(depth, softness):
        hard = voxel_ao(depth, gb.normals, gb.K, **kw)
        soft = [voxel_ao(depth, gb.normals, gb.K, differentiable="soft", softness=s, **kw) for s in softness]
        return [float((ao - hard).abs()[fg].mean()) for ao in soft]

    measured = errors(gb.depth, (0.01, 0.0003))
    assert measured[0] > measured[1] and measured[1] < 0.005, measured
    exact = errors(on_edge, (0.003, 0.0003))
    assert exact[0] > 4 * exact[1] and exact[1] < 0.001 and exact[1] < 0.3 * measured[1], (exact, measured)


def test_mesh_voxel_ao_straight_through_is_the_hard_output(mesh_render):
    """mesh_voxel_ao(differentiable='straight_through'): the hard mesh-layer
    output bit for bit, the soft march's gradient (= differentiable="soft"'s)."""
    mesh, cam, gb, _, _, _ = mesh_render
    hard = vs.methods.mesh_voxel_ao(mesh, [cam], gb.depth, gb.normals, gb.K, 1.0, "fast")
    grads = []
    for mode in ("straight_through", "soft"):
        d, n = gb.depth.clone().requires_grad_(True), gb.normals.clone().requires_grad_(True)
        out = vs.methods.mesh_voxel_ao(mesh, [cam], d, n, gb.K, 1.0, "fast", differentiable=mode, softness=0.05)
        if mode == "straight_through":
            assert out.dtype == hard.dtype and torch.equal(out, hard)
        else:
            assert 0 < (out - hard).abs().max() < 0.5
        (out * torch.linspace(0, 1, out.numel()).view_as(out)).sum().backward()
        grads.append((d.grad, n.grad))
    (dg_st, ng_st), (dg_soft, ng_soft) = grads
    assert torch.isfinite(dg_st).all() and dg_st.abs().sum() > 0 and ng_st.abs().sum() > 0
    assert torch.equal(dg_st, dg_soft) and torch.equal(ng_st, ng_soft)


@pytest.mark.parametrize("dtype", [torch.float32, torch.float16, torch.bfloat16])
def test_mesh_layers_gradient_is_finite_and_zero_on_background(dtype):
    """Background pixels (NaN, negative, 0, inf) whose columns hold a mesh's
    runs: finite gradients in the input's dtype, 0 on background, AO 1 there."""
    depth, normals, K = _bumpy(12, 14)
    depth[0, 0, 5, :3] = 0.0
    depth[0, 0, 6, :3] = float("inf")
    vox = _layered(depth)
    depth, normals = depth.to(dtype).requires_grad_(True), normals.to(dtype).requires_grad_(True)
    ao = voxel_ao(depth, normals, K, radius=1.0, preset="fast", voxels=vox, near=1.5, far=5.0, differentiable="soft")
    assert ao.dtype == dtype
    ao.float().sum().backward()
    bg = ~foreground(depth.detach())
    assert depth.grad.dtype == dtype and torch.isfinite(depth.grad).all() and torch.isfinite(normals.grad).all()
    assert (depth.grad[bg] == 0).all() and (normals.grad.permute(1, 0, 2, 3)[:, bg[:, 0]] == 0).all()
    assert (ao.detach()[bg] == 1).all() and depth.grad[~bg].abs().sum() > 0


def test_kept_graph_with_mesh_layers_adds_the_runs_alone(mesh_render):
    """What autograd keeps with mesh-layer voxels: the depth-only march's
    storages, less its 1-byte ``holds`` mask, plus the runs (R slots of
    KEPT_BYTES_PER_RUN) and the own bins (2): the same for 2 x 2 and 8 x 32
    rays x steps (and the depth-only march's the same for any, tested above)."""
    _, _, gb, vox, near, far = mesh_render
    R = column_runs(vox).shape[1]
    assert R == 2

    def saved_bytes(directions, steps, voxels):
        storages = {}

        def pack(t):
            storages[t.untyped_storage().data_ptr()] = t.untyped_storage().nbytes()
            return t

        d = gb.depth.clone().requires_grad_(True)
        grid = dict(voxels=voxels) if voxels is not None else dict(bins=vox.shape[1] * 32)
        with torch.autograd.graph.saved_tensors_hooks(pack, lambda t: t):
            voxel_ao(d, gb.normals, gb.K, radius=1.0, preset="balanced", directions=directions, steps=steps,
                     near=near, far=far, differentiable="soft", **grid)
        return sum(storages.values())

    small, large, plain = saved_bytes(2, 2, vox), saved_bytes(8, 32, vox), saved_bytes(2, 2, None)
    pixels = gb.depth.numel()
    assert small == large and large - plain == (KEPT_BYTES_PER_RUN * R + 2 - 1) * pixels, (small, large, plain)
    assert large <= (KEPT_BYTES_PER_PIXEL + 1 + KEPT_BYTES_PER_RUN * R) * pixels


def test_mesh_layer_refusals():
    depth, normals, K = _bumpy()
    vox = _layered(depth)
    kw = dict(radius=1.0, preset="fast", near=1.5, far=5.0, differentiable="soft")
    for bad in (vox.long(), vox[..., :-1], vox[0], torch.cat([vox, vox])):
        with pytest.raises(ValueError, match=r"`voxels` must be int32 of shape \(B, NW, H, W\) = \(1, NW, 6, 7\)"):
            voxel_ao(depth, normals, K, voxels=bad, **kw)
    with pytest.raises(ValueError, match="pass the `near` and `far`"):
        voxel_ao(depth, normals, K, radius=1.0, preset="fast", voxels=vox, differentiable="straight_through")
    with pytest.raises(ValueError, match="thickness"):
        voxel_ao(depth, normals, K, voxels=vox, thickness=torch.tensor(0.4, requires_grad=True), **kw)
    with pytest.raises(ValueError, match="oriented preset"), pytest.warns(DeprecationWarning, match="poster_ao"):
        voxel_ao(depth, preset="poster", voxels=vox, near=1.5, far=5.0, differentiable="soft")


def test_gradcheck_with_the_tone_curve_float64():
    """A toned preset (the fitted preset's kind) keeps the exact gradient."""
    depth, normals, K = _bumpy()
    cfg = dataclasses.replace(get_preset("fast"), directions=3, steps=4, blur=False, occlusion_gain=1.2,
                              exponent=0.8, sensor_bias=0, thickness_per_extent=None)  # held fixed, as SMALL says
    depth.requires_grad_(True)
    assert torch.autograd.gradcheck(
        lambda d: soft_oriented_ao(d, normals, K, radius=1.0, config=dataclasses.replace(cfg, bins=32, softness=0.2),
                                   near=1.5, far=5.0),
        (depth,), eps=1e-6, atol=1e-6, rtol=1e-4)
