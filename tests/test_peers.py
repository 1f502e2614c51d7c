"""The screen-space peers (SSAO, HBAO, GTAO, VBAO) on real pyrender renders
and against the Embree reference."""
import pytest
import torch
import trimesh

from vsao_torch import Camera, demo_scene, look_at, pixel_rays, reference_ao, render_gbuffer, score
from vsao_torch.methods import GTAO, HBAO, PEERS, SSAO, VBAO


def _box(extents, centre):
    return trimesh.creation.box(extents, trimesh.transformations.translation_matrix(centre))


@pytest.mark.parametrize("name", list(PEERS))
def test_open_plane_is_one(name):
    for eye in ((0.5, 2.0, 3.0), (0.0, 0.4, 6.0)):  # oblique, and grazing toward the horizon
        cam = Camera.from_fov(64, 48, 60, look_at(eye, (0, 0, 0)))
        gb = render_gbuffer(_box((50.0, 0.1, 50.0), (0, -0.05, 0)), cam)
        fg = gb.depth > 0
        assert fg.float().mean() > 0.4
        for normals in (gb.normals, None):  # rendered, and estimated from depth
            ao = PEERS[name](gb.depth, normals, gb.K, radius=1.0)
            assert (ao[fg] == 1).all(), (eye, float(ao[fg].min()))


# Mean AO of floor pixels within 0.05 of the wall's foot must approach 0.5 as
# R grows (the reference gives 0.519, 0.504 at R = 1, 4). Each estimator keeps a
# bias of its own; measured at R = 4: ssao 0.644, hbao 0.580, gtao 0.596,
# vbao 0.538 (SSAO counts hemisphere volume, and its kernel points leave the
# image). The bounds are those plus a margin.
WALL_BOUND = {"ssao": 0.17, "hbao": 0.11, "gtao": 0.12, "vbao": 0.07}


@pytest.fixture(scope="module")
def floor_and_wall():
    scene = trimesh.util.concatenate([_box((40, 0.1, 40), (0, -0.05, 0)), _box((0.1, 40, 40), (-0.05, 0, 0))])
    cam = Camera.from_fov(96, 72, 35, look_at((9.0, 5.0, 1.5), (0.0, 0.8, 0.0)))
    gb = render_gbuffer(scene, cam)
    c2w = torch.tensor(cam.cam_to_world, dtype=torch.float64)
    p = pixel_rays(gb.K.double(), 72, 96) * gb.depth.double()
    pw = torch.einsum("ij,bjhw->bihw", c2w[:3, :3], p) + c2w[:3, 3].view(1, 3, 1, 1)
    foot = (gb.depth[:, 0] > 0) & (pw[:, 0] > 0) & (pw[:, 0] < 0.05) & (pw[:, 1].abs() < 1e-3)
    assert foot.sum() >= 20
    return gb, foot


@pytest.mark.parametrize("name", list(PEERS))
def test_floor_beside_tall_wall_tends_to_half(name, floor_and_wall):
    gb, foot = floor_and_wall
    a = [float(PEERS[name](gb.depth, gb.normals, gb.K, radius=r)[:, 0][foot].mean()) for r in (1.0, 4.0)]
    assert a[1] < a[0]
    assert abs(a[1] - 0.5) < WALL_BOUND[name], a


@pytest.fixture(scope="module")
def demo_small():
    mesh, cam = demo_scene(128, 96)
    gb = render_gbuffer(mesh, cam)
    ref = reference_ao(mesh, cam, 1.0, spp=256, seed=0)
    return gb, ref


# Against a 256-spp reference on the built-in scene at 128x96: an operator
# that ignored geometry (constant 1) scores SSIM 0.65 here.
@pytest.mark.parametrize("name", list(PEERS))
def test_tracks_the_reference_on_a_real_render(name, demo_small):
    gb, ref = demo_small
    fg = gb.depth > 0
    ao = PEERS[name](gb.depth, gb.normals, gb.K, radius=1.0)
    assert ao.shape == gb.depth.shape and ao.dtype == gb.depth.dtype
    assert (ao[~fg] == 1).all() and (ao >= 0).all() and (ao <= 1).all()
    s = score(ao, ref.ao, fg)
    assert s["ssim"] > 0.8 and s["mae"] < 0.08, s
    ones = score(torch.ones_like(ao), ref.ao, fg)
    assert s["ssim"] > ones["ssim"] + 0.15 and s["contact_mae"] < 0.6 * ones["contact_mae"], (s, ones)
    # more samples, closer (the estimator converges toward its own limit, which is near the reference)
    more = dict(ssao=dict(samples=64), hbao=dict(directions=16, steps=12), gtao=dict(directions=12, steps=12),
                vbao=dict(directions=12, steps=12))[name]
    assert score(PEERS[name](gb.depth, gb.normals, gb.K, radius=1.0, **more), ref.ao, fg)["mae"] < s["mae"] + 0.005


def test_vbao_thin_occluder_lets_light_behind():
    """A thin slab floating above a floor: GTAO's horizon shades the whole arc
    under it (infinite thickness), VBAO with a thin thickness leaves the
    sectors behind the slab open, so it is lighter there; both darker than 1."""
    scene = trimesh.util.concatenate([_box((10, 0.1, 10), (0, -0.05, 0)), _box((0.6, 0.05, 0.6), (0, 0.35, 0))])
    cam = Camera.from_fov(80, 60, 40, look_at((2.5, 2.0, 2.5), (0, 0.1, 0)))
    gb = render_gbuffer(scene, cam)
    up = torch.einsum("j,bjhw->bhw", torch.tensor(cam.cam_to_world, dtype=torch.float32)[1, :3], gb.normals)
    floor = (gb.depth > 0) & (up[:, None] > 0.9)  # up-facing pixels (floor and slab top)
    assert floor.sum() > 500
    g = GTAO(radius=1.0)(gb.depth, gb.normals, gb.K)
    thin = VBAO(radius=1.0, thickness=0.05)(gb.depth, gb.normals, gb.K)
    thick = VBAO(radius=1.0, thickness=100.0)(gb.depth, gb.normals, gb.K)
    assert (thin >= thick - 1e-6)[floor].all() and (thin - thick)[floor].max() > 0.05
    assert g[floor].min() < 0.9


def test_modules_match_functions_and_batch_equals_items(demo_small):
    gb, _ = demo_small
    d = torch.cat([gb.depth, gb.depth.flip(-1)])
    n = torch.cat([gb.normals, gb.normals.flip(-1) * torch.tensor([-1.0, 1, 1]).view(1, 3, 1, 1)])
    for name, mod in (("ssao", SSAO), ("hbao", HBAO), ("gtao", GTAO), ("vbao", VBAO)):
        m = mod(radius=0.7, blur=False)
        assert "radius=0.7" in repr(m)
        both = m(d, n, gb.K)
        assert torch.equal(both, PEERS[name](d, n, gb.K, radius=0.7, blur=False))
        assert torch.equal(both[1:], m(d[1:], n[1:], gb.K))
        assert (PEERS[name](d, n, gb.K, radius=0.0) == 1).all()


#: Small sample counts for the compile test: the traced graph grows with them, the code traced does not.
COMPILE_COUNTS = {"ssao": dict(samples=4), "hbao": dict(directions=2, steps=2), "gtao": dict(directions=2, steps=2),
                  "vbao": dict(directions=2, steps=2)}


@pytest.mark.parametrize("name", list(PEERS))
def test_torch_compile_traces_and_matches(name):
    torch._dynamo.reset()
    depth = torch.rand(1, 1, 10, 12, generator=torch.Generator().manual_seed(7)) + 1
    K = torch.tensor([[12.0, 0, 6], [0, 12.0, 5], [0, 0, 1]])
    fn, kw = PEERS[name], COMPILE_COUNTS[name]
    compiled = torch.compile(lambda d: fn(d, None, K, radius=0.5, **kw), backend="aot_eager")
    assert torch.equal(compiled(depth), fn(depth, None, K, radius=0.5, **kw))


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")
def test_cuda_matches_cpu(demo_small):
    gb, _ = demo_small
    for fn in PEERS.values():
        cpu = fn(gb.depth, gb.normals, gb.K, radius=1.0)
        gpu = fn(gb.depth.cuda(), gb.normals.cuda(), gb.K.cuda(), radius=1.0).cpu()
        assert (cpu - gpu).abs().max() < 1e-4
