"""The operators under careless or hostile input (issue 21): what the
conventions say happens, or one clear error naming the argument."""
import math

import pytest
import torch

import vsao_torch as vs
from vsao_torch.geometry import usable_normals

ORIENTED = ("fast", "balanced", "accurate")
PEERS = ("ssao", "hbao", "gtao", "vbao")


@pytest.fixture(scope="module")
def view():
    mesh, cam = vs.demo_scene(40, 30)
    gb = vs.render_gbuffer(mesh, cam)
    return gb.depth, gb.normals, gb.K


def _facing(depth, K):
    """The camera-facing normals of the conventions, written out: -x / |x| at each pixel centre."""
    B, _, H, W = depth.shape
    j = (torch.arange(W, dtype=torch.float64) + 0.5).view(1, W).expand(H, W)
    i = (torch.arange(H, dtype=torch.float64) + 0.5).view(H, 1).expand(H, W)
    k = K[0].double()
    x = torch.stack([(j - k[0, 2]) / k[0, 0], -(i - k[1, 2]) / k[1, 1], -torch.ones(H, W, dtype=torch.float64)])
    return (-x / x.norm(dim=0)).float().expand(B, 3, H, W).clone()


def _run(method, d, n, K):
    if method in ORIENTED:
        return vs.voxel_ao(d, n, K, radius=1.0, preset=method)
    return getattr(vs, method)(d, n, K, radius=1.0)


@pytest.mark.parametrize("method", ORIENTED + PEERS)
def test_missing_normals_face_the_camera_in_every_method_and_the_blur(view, method):
    """Zero, tiny (below 1e-6) and NaN normals are no normals: every method,
    its blur included, reads the camera-facing normal there (0.1 gave AO 0 on
    every foreground pixel through the blur)."""
    d, n, K = view
    fg = d > 0
    want = _run(method, d, torch.where(fg, _facing(d, K), torch.zeros_like(n)), K)
    assert want[fg].min() > 0.05  # an open, lit result, not the blur's 0
    for bad in (torch.zeros_like(n), n * 1e-20, torch.full_like(n, math.nan)):
        assert torch.equal(_run(method, d, bad, K), want)


@pytest.mark.parametrize("method", ORIENTED + PEERS)
def test_normals_off_unit_length_are_normalised(view, method):
    """A normal of any finite length is its direction (1e20 gave AO 1 through the blur)."""
    d, n, K = view
    want = _run(method, d, n, K)
    for scale in (1e20, 3.0, 1e-3):
        assert torch.allclose(_run(method, d, n * scale, K), want, atol=1e-5, rtol=0), scale


def test_usable_normals_keeps_unit_normals_as_they_are(view):
    d, n, K = view
    assert usable_normals(n, d, K) is n  # rendered normals: the same tensor, bit for bit
    half = n.half()
    assert usable_normals(half, d, K) is half


BAD_K = {
    "zero": torch.zeros(3, 3),
    "fx = 0": torch.tensor([[0.0, 0, 20], [0, 40, 15], [0, 0, 1]]),
    "fx < 0": torch.tensor([[-40.0, 0, 20], [0, 40, 15], [0, 0, 1]]),
    "NaN": torch.tensor([[math.nan, 0, 20], [0, 40, 15], [0, 0, 1]]),
    "inf": torch.tensor([[40.0, 0, math.inf], [0, 40, 15], [0, 0, 1]]),
    "skew": torch.tensor([[40.0, 0.5, 20], [0, 40, 15], [0, 0, 1]]),
    "last row": torch.tensor([[40.0, 0, 20], [0, 40, 15], [0, 0, 0]]),
    "fx 1e300": torch.tensor([[1e300, 0, 20], [0, 1e300, 15], [0, 0, 1]], dtype=torch.float64),
    "fx 1e-300": torch.tensor([[1e-300, 0, 20], [0, 1e-300, 15], [0, 0, 1]], dtype=torch.float64),
}


@pytest.mark.parametrize("case", sorted(BAD_K))
def test_intrinsics_are_checked_in_every_method(view, case):
    """K = 0, fx = 0, NaN or inf gave AO 1 everywhere, fx < 0 a mean of 0.014,
    skew and a zero last row were ignored: each is now one error naming K."""
    d, n, _ = view
    K = BAD_K[case]
    for method in ORIENTED + PEERS:
        with pytest.raises(ValueError, match="`K`"):
            _run(method, d, n, K)
    with pytest.raises(ValueError, match="`K`"):
        vs.normals_from_depth(d, K)


@pytest.mark.parametrize("shape", [(1, 1, 0, 0), (1, 1, 0, 5), (0, 1, 5, 5)])
def test_an_empty_depth_is_one_error_naming_depth(shape):
    """A (1, 1, 0, 0) depth gave `narrow(): length must be non-negative`, batch 0
    `max() arg is an empty sequence`."""
    d = torch.ones(shape)
    K = torch.tensor([[4.0, 0, 2], [0, 4.0, 2], [0, 0, 1]])
    for run in (lambda: vs.voxel_ao(d, None, K, radius=1.0), lambda: vs.poster_ao(d),
                lambda: vs.hbao(d, None, K, radius=1.0)):
        with pytest.raises(ValueError, match="`depth` must hold at least one image"):
            run()


@pytest.mark.parametrize("shape", [(1, 1, 1, 64), (1, 1, 64, 1), (1, 1, 1, 1)])
def test_one_pixel_dimensions_work(shape):
    d = torch.rand(shape, generator=torch.Generator().manual_seed(0)) + 2
    K = torch.tensor([[30.0, 0, shape[3] / 2], [0, 30.0, shape[2] / 2], [0, 0, 1]])
    for method in ORIENTED + PEERS:
        ao = _run(method, d, None, K)
        assert ao.shape == d.shape and torch.isfinite(ao).all() and (0 <= ao).all() and (ao <= 1).all()
    assert vs.poster_ao(d).shape == d.shape


def test_sample_counts_are_bounded_with_a_line_naming_them(view):
    """directions=10**6 ran past 60 s on a 48x36 image without a word."""
    d, n, K = view
    for name in ("directions", "steps"):
        with pytest.raises(ValueError, match=f"`{name}` must be at most 4096"):
            vs.voxel_ao(d, n, K, radius=1.0, **{name: 10 ** 6})
