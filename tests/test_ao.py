import numpy as np
import pytest
import torch

import inspect
import warnings

import vsao_torch as vs
from vsao_torch import DEFAULT_PRESET, VoxelAO, poster_ao, voxel_ao
from vsao_torch.methods.poster import box_counts
from vsao_torch.testing import dense_box_counts
from vsao_torch.voxel import depth_bins, pack_bins


@pytest.mark.parametrize("bins,window,thickness", [(64, (3, 9), 1), (128, (7, 33), None), (32, (5, 31), 4),
                                                   (256, (3, 65), 7)])
def test_counts_equal_dense_oracle(bins, window, thickness):
    g = torch.Generator().manual_seed(bins + window[1])
    depth = torch.rand(2, 1, 8, 10, generator=g) * 3 + 1
    depth[0, 0, 0, :4] = 0
    depth[1, 0, 5:, 7:] = float("inf")
    k = depth_bins(depth, 1.0, 4.0, bins)
    vox = pack_bins(k, bins, thickness)
    s, n = box_counts(vox, k, window)
    s_o, n_o = dense_box_counts(vox, k, window)
    assert np.array_equal(s.numpy(), s_o) and np.array_equal(n.numpy(), n_o)


def test_poster_plane_value_is_exact():
    # Fronto-parallel plane, solid behind: each interior box has 49 columns with
    # 17 set bins (own + 16 behind): A = 1 - (49 * 17 - 1) / (7 * 7 * 33 - 1).
    depth = torch.full((1, 1, 20, 20), 2.0)
    depth[0, 0, 0, 0] = 1.0  # fixes the range so the plane sits mid-column
    depth[0, 0, -1, -1] = 3.0
    ao = poster_ao(depth)
    assert ao[0, 0, 5:15, 5:15].allclose(torch.tensor(1 - 832 / 1616, dtype=torch.float32), atol=0, rtol=0)


def test_background_is_one_and_range_and_dtype():
    g = torch.Generator().manual_seed(0)
    for dt in (torch.float32, torch.float64, torch.float16, torch.bfloat16):
        depth = (torch.rand(2, 1, 12, 16, generator=g) * 2 + 1).to(dt)
        depth[:, :, :3] = 0
        ao = poster_ao(depth)
        assert ao.dtype == dt
        assert (ao[:, :, :3] == 1).all()
        assert torch.isfinite(ao.float()).all() and ao.min() >= 0 and ao.max() <= 1


def test_batch_equals_items():
    g = torch.Generator().manual_seed(1)
    depth = torch.rand(3, 1, 10, 12, generator=g) + 1
    full = poster_ao(depth)
    for b in range(3):
        assert torch.equal(full[b:b + 1], poster_ao(depth[b:b + 1]))


def test_module_matches_function_and_validates():
    depth = torch.rand(1, 1, 9, 9) + 1
    K = torch.tensor([[9.0, 0, 4.5], [0, 9.0, 4.5], [0, 0, 1]])
    assert torch.equal(VoxelAO(radius=0.5)(depth, None, K), voxel_ao(depth, None, K, radius=0.5))
    assert "balanced" in repr(VoxelAO(radius=0.5))
    with pytest.raises(ValueError, match="preset"):
        voxel_ao(depth, preset="nope")
    with pytest.raises(ValueError, match="window"):
        poster_ao(depth, window=(4, 33))
    with pytest.raises(ValueError, match="no setting `window`"):
        voxel_ao(depth, None, K, radius=0.5, window=(7, 33))
    with pytest.raises(ValueError, match="normals"):
        voxel_ao(depth, torch.zeros(1, 2, 9, 9))
    with pytest.raises(ValueError, match="K"):
        voxel_ao(depth, None, torch.eye(4))


def test_all_background_and_single_pixel():
    assert (poster_ao(torch.zeros(2, 1, 5, 5)) == 1).all()
    K = torch.tensor([[5.0, 0, 2.5], [0, 5.0, 2.5], [0, 0, 1]])
    assert (voxel_ao(torch.zeros(2, 1, 5, 5), None, K, radius=1.0) == 1).all()
    d = torch.zeros(1, 1, 5, 5)
    d[0, 0, 2, 2] = 3.0
    ao = poster_ao(d)
    assert torch.isfinite(ao).all() and 0 <= ao[0, 0, 2, 2] <= 1


def test_voxel_ao_on_real_render_darkens_creases(bunny_on_floor):
    from vsao_torch import render_gbuffer

    scene, cam = bunny_on_floor
    gb = render_gbuffer(scene, cam(64, 48))
    ao = voxel_ao(gb.depth, gb.normals, gb.K, radius=0.3)
    fg = gb.depth > 0
    assert fg.sum() > 500 and ao[fg].std() > 0.01  # not constant on a real scene
    assert (ao[~fg] == 1).all()


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")
def test_cuda_matches_cpu():
    depth = torch.rand(2, 1, 16, 16) + 1
    assert torch.equal(poster_ao(depth.cuda()).cpu(), poster_ao(depth))


def test_torch_compile_traces_and_matches():
    # aot_eager exercises dynamo tracing and AOT autograd without inductor's
    # minute-long C++ build on CPU; graph breaks (nonzero, .any()) are expected.
    torch._dynamo.reset()
    depth = torch.rand(2, 1, 12, 12, generator=torch.Generator().manual_seed(5)) + 1
    compiled = torch.compile(poster_ao, backend="aot_eager")
    assert torch.equal(compiled(depth), poster_ao(depth))


def test_tone_curve_of_a_preset_is_applied_after_the_blur(bunny_on_floor):
    """A preset's (occlusion_gain, exponent) is screen.tone on the untoned
    estimate (computed in float64 before the float32 output: within 1e-6 of
    toning that output), hard and soft; bad values are refused."""
    import dataclasses

    from vsao_torch import render_gbuffer
    from vsao_torch.methods.presets import OrientedPreset, get_preset
    from vsao_torch.methods.screen import tone
    from vsao_torch.methods.soft import soft_oriented_ao
    from vsao_torch.methods.vsao import oriented_ao

    scene, camera = bunny_on_floor
    gb = render_gbuffer(scene, camera(48, 36))
    plain = dataclasses.replace(get_preset("fast"), bins=128)
    toned = dataclasses.replace(plain, occlusion_gain=1.3, exponent=0.7)
    kw = dict(radius=0.3, near=1.0, far=8.0)
    for run in (oriented_ao, soft_oriented_ao):
        a = run(gb.depth, gb.normals, gb.K, config=plain, **kw)
        b = run(gb.depth, gb.normals, gb.K, config=toned, **kw)
        fg = gb.depth > 0
        assert torch.allclose(b[fg], tone(a, 1.3, 0.7)[fg], atol=1e-6, rtol=0) and torch.equal(b[~fg], a[~fg])
        assert (b[fg] < a[fg] - 0.01).any()
    for bad in (0.0, -1.0, float("inf"), float("nan"), True):
        with pytest.raises(ValueError, match="exponent"):
            OrientedPreset(directions=2, steps=2, bins_per_radius=12, exponent=bad)


def test_one_default_preset_for_every_entry_point():
    """`balanced` wherever a preset is not named: function, Module, mesh
    layers, the DataLoader transform and the registry's methods."""
    from vsao_torch.dataset import AddAO
    from vsao_torch.methods.registry import _vsao

    assert DEFAULT_PRESET == "balanced"
    for fn in (voxel_ao, VoxelAO.__init__, vs.mesh_voxel_ao, AddAO.__init__, _vsao):
        assert inspect.signature(fn).parameters["preset"].default == DEFAULT_PRESET, fn
    depth = torch.rand(1, 1, 9, 9, generator=torch.Generator().manual_seed(2)) + 1
    K = torch.tensor([[9.0, 0, 4.5], [0, 9.0, 4.5], [0, 0, 1]])
    assert torch.equal(voxel_ao(depth, None, K, radius=0.5), voxel_ao(depth, None, K, radius=0.5, preset="balanced"))
    with pytest.raises(ValueError, match="radius"):
        voxel_ao(depth, None, K)  # the default takes R: there is no silent fixed-size box


def test_poster_by_name_is_the_box_count_and_says_what_it_ignores():
    """voxel_ao(preset="poster") still runs poster_ao (scripts written before
    0.2), with a DeprecationWarning; a radius it ignores is warned about."""
    g = torch.Generator().manual_seed(3)
    depth = torch.rand(2, 1, 10, 12, generator=g) + 1
    with pytest.warns(DeprecationWarning, match="poster_ao"):
        old = voxel_ao(depth, preset="poster", bins=64)
    assert torch.equal(old, poster_ao(depth, bins=64))
    with pytest.warns(UserWarning, match="radius=0.01 is ignored"):
        voxel_ao(depth, preset="poster", radius=0.01)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the box count itself warns of nothing
        poster_ao(depth)
    with pytest.raises(ValueError, match="no setting `directions`"):
        poster_ao(depth, directions=4)
    with pytest.raises(ValueError, match="no setting `radius`"):
        poster_ao(depth, radius=1.0)  # the box has no radius: refused where it is called by its own name


def test_preset_settings_come_as_overrides_of_its_config(bunny_on_floor):
    """A keyword naming a preset field overrides it; the config itself may be
    passed; unknown names are refused naming the fields there are."""
    import dataclasses

    scene, camera = bunny_on_floor
    gb = vs.render_gbuffer(scene, camera(32, 24))
    cfg = dataclasses.replace(vs.PRESETS["accurate"], blur=False, directions=5)
    a = voxel_ao(gb.depth, gb.normals, gb.K, radius=0.3, preset="accurate", blur=False, directions=5)
    assert torch.equal(a, voxel_ao(gb.depth, gb.normals, gb.K, radius=0.3, preset=cfg))
    assert not torch.equal(a, voxel_ao(gb.depth, gb.normals, gb.K, radius=0.3, preset="accurate"))
    with pytest.raises(ValueError, match="has no setting `blurr`.*`blur`"):
        voxel_ao(gb.depth, gb.normals, gb.K, radius=0.3, blurr=False)
    with pytest.raises(ValueError, match="`thickness` must be"):
        voxel_ao(gb.depth, gb.normals, gb.K, radius=0.3, thickness=-1.0)


def test_one_spelling_of_the_gradient_mode():
    """differentiable= None, "soft" or "straight_through"; the booleans of
    before 0.2 still work, with a DeprecationWarning."""
    g = torch.Generator().manual_seed(4)
    depth = torch.rand(1, 1, 8, 8, generator=g) + 2
    K = torch.tensor([[8.0, 0, 4.0], [0, 8.0, 4.0], [0, 0, 1]])
    kw = dict(radius=0.5, preset="fast", directions=2, steps=3)
    soft = voxel_ao(depth, None, K, differentiable="soft", **kw)
    with pytest.warns(DeprecationWarning, match="'soft'"):
        assert torch.equal(voxel_ao(depth, None, K, differentiable=True, **kw), soft)
    with pytest.warns(DeprecationWarning, match="None"):
        assert torch.equal(voxel_ao(depth, None, K, differentiable=False, **kw), voxel_ao(depth, None, K, **kw))
    with pytest.raises(ValueError, match="differentiable"):
        voxel_ao(depth, None, K, differentiable="hard", **kw)
