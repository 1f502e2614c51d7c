"""The method registry that the command line, the benchmarks and these tests
read; the typed presets; the one unit of thickness; the Gaussian SSIM."""
import dataclasses
import math

import numpy as np
import pytest
import torch

import vsao_torch as vs
from vsao_torch.constants import EXTENT_CAP
from vsao_torch.methods.registry import METHODS, Inputs
from vsao_torch.voxel import depth_bins, fit_depth_range, pack_bins


@pytest.fixture(scope="module")
def small_view():
    mesh, cam = vs.demo_scene(48, 36)
    gb = vs.render_gbuffer(mesh, cam)
    return Inputs(gb.depth, gb.normals, gb.K, mesh, [cam])


@pytest.mark.parametrize("name", list(METHODS))
def test_every_method_runs_through_the_registry(name, small_view):
    m = METHODS[name]
    counts = {c.name: 2 for c in m.counts if c.name in m.counts_taken(preset="fast")}
    settings = dict(preset="fast") if "preset" in m.settings else {}
    ao = m(small_view, 1.0, **settings, **counts)
    fg = small_view.depth > 0
    assert ao.shape == small_view.depth.shape and (ao[~fg] == 1).all() and (ao[fg] < 1).any()
    assert m.label and m.summary and set(m.needs) <= {"depth", "normals", "K", "mesh", "cameras"}


def test_registry_equals_the_functions(small_view):
    x, R = small_view, 0.8
    assert torch.equal(METHODS["vsao"](x, R, preset="balanced", directions=4),
                       vs.voxel_ao(x.depth, x.normals, x.K, radius=R, preset="balanced", directions=4))
    assert torch.equal(METHODS["vsao"](x, R, preset="poster"), vs.poster_ao(x.depth))
    assert torch.equal(METHODS["vsao mesh"](x, R), vs.mesh_voxel_ao(x.mesh, x.cameras[0], x.depth, x.normals, x.K, R))
    assert torch.equal(METHODS["gtao"](x, R, directions=3), vs.gtao(x.depth, x.normals, x.K, radius=R, directions=3))
    assert torch.equal(METHODS["vsao mesh"](x, R, preset="fast"),
                       vs.mesh_voxel_ao(x.mesh, x.cameras[0], x.depth, x.normals, x.K, R, "fast"))


@pytest.mark.parametrize("name,kw,msg", [
    ("ssao", dict(steps=3), "does not take `steps`"),
    ("vsao", dict(preset="poster", directions=4), "does not take `directions`"),
    ("vsao mesh", dict(preset="poster"), "`preset` must be one of"),
    ("hbao", dict(directions=0), r"`directions` must be an integer in \[1"),
    ("reference", dict(spp=2.5), "`spp` must be an integer"),
])
def test_registry_rejects_what_a_method_does_not_take(name, kw, msg, small_view):
    with pytest.raises(ValueError, match=msg):
        METHODS[name](small_view, 1.0, **kw)


def test_registry_names_missing_inputs():
    with pytest.raises(ValueError, match="needs mesh, cameras"):
        METHODS["reference"](Inputs(), 1.0)


def test_presets_are_frozen_typed_configs():
    p = vs.PRESETS["balanced"]
    with pytest.raises(dataclasses.FrozenInstanceError):
        p.directions = 3
    assert p["directions"] == p.directions and p.get("steps") == p.steps and list(p.keys())[0] == "directions"
    with pytest.raises(KeyError):
        p["nope"]
    assert vs.PRESETS["poster"].thickness == math.inf


def test_thickness_is_scene_units_for_every_preset():
    """The poster's thickness is scene units too; its bins derive from the bin depth."""
    g = torch.Generator().manual_seed(3)
    depth = torch.rand(1, 1, 12, 14, generator=g) * 2 + 1
    near, far = fit_depth_range(depth)
    bin_size = float((far - near) / 128)
    for bins_wanted in (1, 5, 40):
        th = bins_wanted * bin_size * 0.999  # just under a whole number of bins: rounds up to it
        k = depth_bins(depth, near, far, 128)
        vox = pack_bins(k, 128, bins_wanted)
        assert torch.equal(vs.poster_ao(depth, thickness=th), vs.poster_ao(depth, voxels=vox, near=near, far=far))
    solid = vs.poster_ao(depth)
    assert torch.equal(solid, vs.poster_ao(depth, thickness=math.inf))
    K = torch.tensor([[14.0, 0, 7], [0, 14.0, 6], [0, 0, 1]])
    a = vs.voxel_ao(depth, None, K, radius=0.5, preset="fast")
    # the extent model's cap (EXTENT_CAP R = 0.5 here) and the slab's 0.5 R, each in scene units
    assert torch.equal(a, vs.voxel_ao(depth, None, K, radius=0.5, preset="fast", thickness=EXTENT_CAP * 0.5))
    slab = vs.voxel_ao(depth, None, K, radius=0.5, preset="fast", thickness_per_extent=None)
    assert torch.equal(slab, vs.voxel_ao(depth, None, K, radius=0.5, preset="fast", thickness_per_extent=None,
                                         thickness=0.25))
    for bad in (0.0, -1.0, float("nan"), "1"):
        with pytest.raises(ValueError, match="`thickness`"):
            vs.voxel_ao(depth, None, K, radius=0.5, preset="fast", thickness=bad)
    with pytest.raises(ValueError, match="`thickness`"):
        vs.vbao(depth, None, K, radius=0.5, thickness=math.inf)


def test_settings_of_one_preset_family_are_refused_by_the_other():
    d = torch.ones(1, 1, 6, 6)
    with pytest.raises(ValueError, match="preset 'poster' has no setting `blur`"):
        vs.poster_ao(d, blur=False)
    with pytest.raises(ValueError, match="preset 'fast' has no setting `window`"):
        vs.voxel_ao(d, None, torch.eye(3), radius=1.0, preset="fast", window=(3, 9))


def test_mesh_voxel_ao_rejects_infinite_radius(small_view):
    x = small_view
    with pytest.raises(ValueError, match="`radius`"):
        vs.mesh_voxel_ao(x.mesh, x.cameras, x.depth, x.normals, x.K, math.inf, "fast")


def test_gaussian_ssim_is_wang_et_al():
    from skimage.metrics import structural_similarity

    g = np.random.default_rng(0)
    a, b = g.random((32, 40)), g.random((32, 40))
    assert vs.ssim(a, a, gaussian=True) == 1.0
    want = structural_similarity(a, b, data_range=1.0, gaussian_weights=True, sigma=1.5, use_sample_covariance=False)
    assert vs.ssim(a, b, gaussian=True) == pytest.approx(want, abs=0)
    assert vs.ssim(a, b, gaussian=True) != vs.ssim(a, b)
    s = vs.score(torch.tensor(a), torch.tensor(b), None)
    assert set(s) == {"ssim", "ssim_gaussian", "mae", "contact_mae", "gross"}
    assert s["gross"] == pytest.approx(float((np.abs(a - b) > 0.5).mean()))
    assert vs.score(a, a, None)["gross"] == 0 and vs.score(np.zeros((8, 8)), np.ones((8, 8)), None)["gross"] == 1
    assert math.isnan(vs.score(a[:8, :8], b[:8, :8], None)["ssim_gaussian"])
    with pytest.raises(ValueError, match="11x11"):
        vs.ssim(a[:8, :8], b[:8, :8], gaussian=True)
