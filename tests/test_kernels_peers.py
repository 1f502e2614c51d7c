"""The fused peer kernels (kernels.peer_ao, numba) against their torch oracle
(methods.screen.peer_ao_torch) on the same inputs: real renders of the demo
scene, a grazing plane, a batch of two intrinsics, odd sizes and random
rough depth with every kind of background and missing normal.

Tolerance: the raw (pre-blur) float64 AO within :data:`TOL` = 1e-12 of the
oracle, background (NaN) in the same pixels, the oriented normals the blur
reads bit for bit. Not bitwise because numba's acos/cos/sin are libm's and
torch's MKL VML's (1 ulp apart on a few % of inputs), and torch sums a
pixel's samples in SIMD lanes; the largest difference seen on these cases is
8e-16 (HBAO), most pixels are bitwise equal (96-100 %)."""
import pytest
import torch
import trimesh

from helpers import plane_view
from vsao_torch import Camera, demo_scene, look_at, render_gbuffer
from vsao_torch import kernels
from vsao_torch.methods import PEERS
from vsao_torch.methods.screen import edge_aware_blur_torch, finish, peer_ao_torch, prepare
from vsao_torch.testing import random_march_case

pytestmark = pytest.mark.skipif(kernels.BACKEND != "numba", reason="numba kernels not installed")

#: Largest |kernel - oracle| allowed on the raw float64 AO (seen: 8e-16).
TOL = 1e-12

#: Per method: its default setting first, then the others tested (1 sample / 1 direction and step,
#: uneven counts, GTAO's hard cut and full fade, VBAO's thin and thick slabs).
SETTINGS = {
    "ssao": [dict(samples=16), dict(samples=1), dict(samples=7)],
    "hbao": [dict(directions=8, steps=6), dict(directions=1, steps=1), dict(directions=3, steps=5)],
    "gtao": [dict(directions=4, steps=8, falloff=0.615), dict(directions=1, steps=1, falloff=0.615),
             dict(directions=3, steps=5, falloff=0.0), dict(directions=2, steps=3, falloff=1.0)],
    "vbao": [dict(directions=4, steps=8, thickness=None), dict(directions=1, steps=1, thickness=None),
             dict(directions=3, steps=5, thickness=0.02), dict(directions=2, steps=4, thickness=5.0)],
}


@pytest.fixture(scope="module")
def cases():
    """name -> (depth, normals or None, K, radius)."""
    mesh, cam = demo_scene(40, 30)
    gb = render_gbuffer(mesh, cam)
    odd_mesh, odd_cam = demo_scene(37, 23)
    odd = render_gbuffer(odd_mesh, odd_cam)
    # two intrinsics in one batch: the demo seen through two fields of view from one pose
    pose = cam.cam_to_world
    two = render_gbuffer(mesh, [Camera.from_fov(40, 30, fov, pose) for fov in (40, 65)])
    assert not torch.equal(two.K[0], two.K[1])
    _, _, graze, _ = plane_view(0.5, 4.0, 40, 30)
    _, _, _, rd, rn, rK, _, _ = random_march_case(0, B=2, H=13, W=17)
    # a finite depth is background where <= 0 too
    rd[1, 0, 0, 0] = -1.0
    return {
        "demo": (gb.depth, gb.normals, gb.K, 0.3),
        "demo64": (gb.depth.double(), gb.normals.double(), gb.K, 0.3),
        "estimated": (gb.depth, None, gb.K, 0.3),
        "estimated64": (gb.depth.double(), None, gb.K, 0.3),
        "odd": (odd.depth, odd.normals, odd.K, 0.5),
        "batch2": (two.depth, two.normals, two.K, 0.3),
        "grazing": (graze.depth, graze.normals, graze.K, 1.0),
        "random": (rd, rn, rK, 0.6),
        "tiny": (rd[:1, :, :1, :7].contiguous(), rn[:1, :, :1, :7].contiguous(), rK[:1], 40.0),
    }


def _both(name, case, params):
    depth, normals, K, radius = case
    normals, K, radius = prepare(depth, normals, K, radius, name)
    got = kernels.peer_ao(name, depth, normals, K, radius, **params)
    want = peer_ao_torch(name, depth, normals, K, radius, **params)
    return got, want


def _assert_close(got, want):
    (a, fa), (b, fb) = got, want
    assert a.dtype == b.dtype == torch.float64 and a.shape == b.shape
    fg = ~torch.isnan(b)
    assert torch.equal(torch.isnan(a), ~fg)
    assert fg.any()
    diff = float((a[fg] - b[fg]).abs().max())
    assert diff <= TOL, diff
    assert torch.equal(fa, fb)  # the blur's normals


@pytest.mark.parametrize("case", ["demo", "demo64", "estimated", "estimated64", "odd", "batch2", "grazing", "random",
                                  "tiny"])
@pytest.mark.parametrize("name", list(SETTINGS))
def test_kernel_matches_the_oracle_at_the_default(name, case, cases):
    _assert_close(*_both(name, cases[case], SETTINGS[name][0]))


@pytest.mark.parametrize("case", ["demo", "random"])
@pytest.mark.parametrize("name,params", [(n, p) for n, ps in SETTINGS.items() for p in ps[1:]])
def test_kernel_matches_the_oracle_at_other_settings(name, params, case, cases):
    _assert_close(*_both(name, cases[case], params))


@pytest.mark.parametrize("name", list(SETTINGS))
def test_threads_change_no_bit(name, cases):
    depth, normals, K, radius = cases["batch2"]
    normals, K, radius = prepare(depth, normals, K, radius, name)
    before = torch.get_num_threads()
    try:
        runs = []
        for t in (1, 3):
            torch.set_num_threads(t)
            runs.append(kernels.peer_ao(name, depth, normals, K, radius, **SETTINGS[name][0])[0])
    finally:
        torch.set_num_threads(before)
    assert torch.equal(runs[0].nan_to_num(-1), runs[1].nan_to_num(-1))


@pytest.mark.parametrize("name", list(SETTINGS))
def test_public_method_is_the_oracle_blurred(name, cases):
    # ssao(...) etc. take the kernel: the same as the oracle's raw AO through the torch blur
    depth, normals, K, radius = cases["demo64"]
    assert kernels.available(depth.device, name)
    got = PEERS[name](depth, normals, K, radius=radius)
    n, Kb, r = prepare(depth, normals, K, radius, name)
    raw, facing = peer_ao_torch(name, depth, n, Kb, r, **SETTINGS[name][0])
    want = finish(edge_aware_blur_torch(raw, depth, facing, r), depth)
    assert got.dtype == torch.float64
    assert float((got - want).abs().max()) <= TOL


def test_an_open_plane_is_one_to_rounding():
    # analytic: an open plane is unoccluded; raw AO 1 to rounding (GTAO's ratio of arcs: 1 - 2e-16),
    # so exactly 1 once cast to the float32 depth (tests/test_peers.py checks that end to end)
    cam = Camera.from_fov(32, 24, 60, look_at((0.5, 2.0, 3.0), (0, 0, 0)))
    gb = render_gbuffer(trimesh.creation.box((50.0, 0.1, 50.0), trimesh.transformations.translation_matrix(
        (0, -0.05, 0))), cam)
    for name in SETTINGS:
        n, K, r = prepare(gb.depth, gb.normals, gb.K, 1.0, name)
        ao, _ = kernels.peer_ao(name, gb.depth, n, K, r, **SETTINGS[name][0])
        fg = gb.depth > 0
        assert float((ao[fg] - 1).abs().max()) <= TOL, name
