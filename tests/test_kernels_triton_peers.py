"""The Triton kernels of the screen-space peers (:mod:`vsao_torch.kernels.peers_triton`: SSAO, HBAO,
GTAO, VBAO) against their torch oracles' raw per-pixel pass (``run_peer`` before the blur and
``finish``), on CPU under the Triton interpreter (``TRITON_INTERPRET=1``, in a subprocess: the
variable must be set before triton is first imported), and compiled for sm_90 without a GPU.

Inputs: a batch of two analytic views (a floor and a sphere resting on it; an upper region that
sees nothing, background; a NaN pixel) with different intrinsics, 20 x 14 (292 foreground pixels),
normals estimated from depth (``screen.prepare``), each method at its defaults and at one direction
(sample) and one step, GTAO also with a hard cut (falloff 0), VBAO with a thickness (both at 2 x 4,
to keep the interpreter's time down); each method again with normals given (:func:`given_normals`:
noisy, one zero, one NaN; fewer slices); and one run on the default tile (four programs an image)
against the one-program tile (bitwise).

Tolerance (float32 kernel against the float64 oracle). The kernel forms every offset from small
terms (see the module docstring), so what is left is float32 rounding. Measured, largest
|kernel - oracle| off threshold flips, estimated normals / given normals: SSAO 6.6e-8 / 1.9e-6,
HBAO 2.6e-7 / 1.1e-6, GTAO 5.2e-7 / 3.3e-6 (8.4e-6 at its defaults, measured once), VBAO 1.2e-7 /
1.2e-7. Given normals are worse because a tangent plane near its pixel's line of sight (d . N near
0) amplifies float32's rounding of the normalised normal into the depth it reconstructs. We allow
:data:`ATOL` = 2e-5 (2.4x the largest). A threshold flip (the pixel a sample falls in, SSAO's depth
test, VBAO's sector floor/ceil and dist <= R) moves a pixel by a whole sample's weight; we allow it
on at most :data:`FLIP_FRACTION` of the foreground pixels, none by more than :data:`FLIP_MAX` (one
sector of a slice). Measured: one VBAO pixel in each of three runs (1/128 of 4 slices at the
defaults, 1.4e-2 and 2.5e-2 of 2), none elsewhere; the one at the defaults is a sample whose arc
reaches 1.8e-6 of a sector past a boundary in float64, below float32's resolution there (1.9e-6 at
32): the oracle sets the sector, the kernel does not. Background (NaN) masks must be identical.
The interpreter is deterministic (numpy), so these are exact repeats; the kernels are plain IEEE
float32 arithmetic (no FMA, no libdevice), so CUDA should give the interpreter's bits (tested
where a GPU exists; not run yet).
"""
import importlib.util
import json
import os
import sys

import pytest
import torch

from triton_harness import ptx_op_counts, run_script, script_main

#: One worker runs the module: its interpreter fixture (one subprocess) is module-scoped.
pytestmark = [pytest.mark.skipif(importlib.util.find_spec("triton") is None, reason="triton not installed"),
              pytest.mark.xdist_group("test_kernels_triton_peers")]

#: Largest |kernel - oracle| of the raw AO off threshold flips (see the module docstring).
ATOL = 2e-5
#: Foreground pixels a threshold flip may move past ATOL (1 %: 2 of the 292 here), and by how much at most
#: (one VBAO sector of a slice that holds all the weight).
FLIP_FRACTION = 0.01
FLIP_MAX = 1 / 32 + ATOL
H, W = 14, 20
#: The one-program tile of a 14 x 20 image (the interpreter's cost is per operation per program).
COVER = (16, 32)
#: The kernels' default tile (as peers_triton.TILE; not imported: that would import the package here).
TILE = (8, 16)
RADIUS = 0.6


# --------------------------------------------------------------------------
# inputs (built here, in the pytest process; the subprocess only runs the kernels)
# --------------------------------------------------------------------------

def _view(K):
    """(1, 1, H, W) float32 depth of a floor (y = -1) and a sphere resting on it, seen by K; the rays
    above the horizon that miss the sphere see nothing (0), one pixel is NaN."""
    fx, fy, cx, cy = (float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2]))
    i, j = torch.meshgrid(torch.arange(H, dtype=torch.float64), torch.arange(W, dtype=torch.float64), indexing="ij")
    d = torch.stack([(j + 0.5 - cx) / fx, -(i + 0.5 - cy) / fy, -torch.ones_like(i)], -1)  # depth 1 along d
    t_floor = torch.where(d[..., 1] < -1e-3, -1.0 / d[..., 1], torch.full_like(i, float("inf")))
    c, r = torch.tensor([0.3, -0.4, -3.5], dtype=torch.float64), 0.6
    b = (d * c).sum(-1)
    dd = (d * d).sum(-1)
    disc = b * b - dd * ((c * c).sum() - r * r)
    t_sph = torch.where(disc > 0, (b - disc.clamp(min=0).sqrt()) / dd, torch.full_like(i, float("inf")))
    z = torch.minimum(t_floor, t_sph)
    z = torch.where(torch.isfinite(z) & (z < 12), z, torch.zeros_like(z))
    z[H - 1, 2] = float("nan")
    return z.float()[None, None]


def batch_case():
    """(depth (2, 1, H, W) float32, K (2, 3, 3) float32): two views with different intrinsics."""
    Ks = torch.tensor([[[18.0, 0, 10.0], [0, 18.0, 5.0], [0, 0, 1]],
                       [[24.0, 0, 9.3], [0, 22.0, 6.1], [0, 0, 1]]], dtype=torch.float32)
    return torch.cat([_view(Ks[0]), _view(Ks[1])]), Ks


#: (method, oracle keyword arguments) of each run.
RUNS = {
    "ssao": {}, "ssao/1": {"samples": 1},
    "hbao": {}, "hbao/1x1": {"directions": 1, "steps": 1},
    "gtao": {}, "gtao/1x1": {"directions": 1, "steps": 1}, "gtao/hard": {"falloff": 0.0, "directions": 2, "steps": 4},
    "vbao": {}, "vbao/1x1": {"directions": 1, "steps": 1}, "vbao/thin": {"thickness": 0.1, "directions": 2, "steps": 4},
    # given normals (given_normals), fewer slices and steps than the defaults to keep the time down
    "ssao/given": {}, "hbao/given": {"directions": 2, "steps": 3}, "gtao/given": {"directions": 2, "steps": 4},
    "vbao/given": {"directions": 2, "steps": 4},
}


def given_normals(depth, K):
    """Normals as a caller gives them: the estimated ones tilted by noise (0.3 per component, so some
    tangent planes lie near their pixels' lines of sight), one zero and one NaN (no normal)."""
    from vsao_torch.methods.screen import prepare

    est, _, _ = prepare(depth, None, K, RADIUS, "test")
    g = torch.Generator().manual_seed(0)
    n = torch.nn.functional.normalize(est + 0.3 * torch.randn(est.shape, generator=g, dtype=est.dtype), dim=1)
    n[0, :, 5, 5] = 0
    n[1, :, 8, 3] = float("nan")
    return n


def case(key):
    """(depth, normals as the caller gives them (None: estimated from depth), K) of run ``key``."""
    depth, K = batch_case()
    return depth, given_normals(depth, K) if key.endswith("/given") else None, K


def oracle_raw(method, depth, K, radius, monkeypatch, normals=None, **kw):
    """The oracle's raw AO: ``run_peer``'s per-pixel pass, what it hands ``finish`` with blur off
    (float64, NaN on background), taken by wrapping the real ``finish``."""
    import importlib

    from vsao_torch.methods import screen

    seen = []

    def finish(ao, d):
        seen.append(ao)
        return screen.finish.__wrapped__(ao, d)

    finish.__wrapped__ = screen.finish
    with monkeypatch.context() as m:
        m.setattr(screen, "finish", finish)
        getattr(importlib.import_module(f"vsao_torch.methods.{method}"), method)(depth, normals, K, radius=radius,
                                                                                 blur=False, **kw)
    assert len(seen) == 1
    return seen[0]


def compare(got, want):
    """(largest |got - want| of the pixels within ATOL, fraction of foreground pixels past it, largest
    |got - want|); the background masks must be the same."""
    assert got.shape == want.shape and got.dtype == want.dtype == torch.float64
    assert torch.equal(torch.isnan(got), torch.isnan(want)), "background (NaN) differs"
    fg = ~torch.isnan(want)
    diff = (got - want)[fg].abs()
    past = diff > ATOL
    return float(diff[~past].max()), float(past.double().mean()), float(diff.max())


# --------------------------------------------------------------------------
# interpreter
# --------------------------------------------------------------------------

@pytest.fixture(scope="module")
def interpreted(tmp_path_factory):
    """(inputs, {key: kernel output}) under TRITON_INTERPRET=1."""
    from vsao_torch.methods.screen import prepare

    def prepared(key):  # what run_peer hands its per-pixel pass
        depth, normals, K = case(key)
        normals, K, _ = prepare(depth, normals, K, RADIUS, "test")
        return depth, normals, K

    runs = {key: (key.split("/")[0], kw, COVER, prepared(key)) for key, kw in RUNS.items()}
    runs["hbao/1x1/tile"] = ("hbao", RUNS["hbao/1x1"], TILE, prepared("hbao/1x1"))
    runs["normals"] = ("normals", {}, COVER, prepared("hbao"))
    d = tmp_path_factory.mktemp("peers_triton")
    torch.save({"radius": RADIUS, "runs": runs}, d / "in.pt")
    run_script(__file__, ["interpret", str(d / "in.pt"), str(d / "out.pt")], {"TRITON_INTERPRET": "1"})
    return runs, torch.load(d / "out.pt")


def test_inputs_have_background_and_both_images_foreground():
    depth, _ = batch_case()
    fg = torch.isfinite(depth) & (depth > 0)
    assert fg[0].any() and fg[1].any() and (~fg[0]).any() and (~fg[1]).any()


@pytest.mark.parametrize("key", list(RUNS))
def test_interpreter_matches_oracle_raw(interpreted, key, monkeypatch):
    _, out = interpreted
    depth, normals, K = case(key)
    want = oracle_raw(key.split("/")[0], depth, K, RADIUS, monkeypatch, normals=normals, **RUNS[key])
    within, frac, most = compare(out[key], want)
    print(f"{key}: max abs {within:.2e} within ATOL; {100 * frac:.2f} % past {ATOL}, largest {most:.2e}")
    assert frac <= FLIP_FRACTION and most <= FLIP_MAX, f"{100 * frac:.2f} % of pixels past {ATOL}, up to {most}"


def test_interpreter_tiles_do_not_change_the_result(interpreted):
    _, out = interpreted
    assert torch.equal(out["hbao/1x1/tile"].nan_to_num(7.0), out["hbao/1x1"].nan_to_num(7.0))


def test_interpreter_oriented_normals_are_the_surfaces(interpreted):
    """oriented_normals_triton: Surface(...).normals, the normals run_peer blurs with, to float32's
    rounding of a unit vector (measured 6e-8), zero on background."""
    from vsao_torch.methods.screen import Surface

    runs, out = interpreted
    want = Surface(*runs["normals"][3]).normals
    got = out["normals"]
    assert got.dtype == torch.float32 and got.shape == want.shape
    assert torch.equal(got == 0, want == 0)
    assert float((got.double() - want).abs().max()) <= 3e-7


@pytest.mark.parametrize("method", ["ssao", "hbao", "gtao", "vbao"])
def test_interpreter_dispatch_recipe_gives_the_methods_output(interpreted, method):
    """The module docstring's dispatcher: the raw kernel AO, blurred with oriented_normals_triton's
    normals and finished, is the method's own output (blur on). Measured: SSAO, HBAO and GTAO within
    1.8e-7 (about an ulp of the float32 output); VBAO's one flipped raw pixel (see above) spread by
    the blur over 20 pixels of its 5 x 5 neighbourhood, by 9.3e-4 at most."""
    import vsao_torch as vs
    from vsao_torch.methods.screen import edge_aware_blur, finish

    runs, out = interpreted
    depth, _, K = runs[method][3]
    got = finish(edge_aware_blur(out[method], depth, out["normals"], RADIUS), depth)
    want = getattr(vs, method)(depth, None, K, radius=RADIUS)
    assert got.dtype == want.dtype == depth.dtype
    diff = (got.double() - want.double()).abs()
    if method == "vbao":
        assert float(diff.max()) <= FLIP_MAX and int((diff > ATOL).sum()) <= 25  # one flip's 5 x 5 taps
    else:
        assert float(diff.max()) <= ATOL


def test_import_does_not_import_triton(interpreted):
    """Checked in the interpreter's fresh process, before its first launch."""
    assert interpreted[1]["triton imported by the import"] is False


@pytest.mark.skipif(os.environ.get("TRITON_INTERPRET") == "1", reason="CPU tensors are allowed under the interpreter")
def test_cpu_tensors_need_the_interpreter():
    from vsao_torch.kernels.peers_triton import hbao_triton

    depth, K = batch_case()
    with pytest.raises(ValueError, match="CUDA tensors"):
        hbao_triton(depth, torch.zeros(2, 3, H, W), K, RADIUS)
    with pytest.raises(ValueError, match="radius"):
        hbao_triton(depth, torch.zeros(2, 3, H, W), K, 0.0)


# --------------------------------------------------------------------------
# the real compiler, without a GPU
# --------------------------------------------------------------------------

def test_compiles_for_sm90_without_fma_or_float64_math(tmp_path):
    """Triton's frontend is stricter than the interpreter: every kernel must compile; the PTX must
    hold no contracted FMA, no approximate division or square root, and no float64 arithmetic (the
    output is converted, nothing computed)."""
    run_script(__file__, ["ptx", str(tmp_path / "ops.json")], {}, timeout=600)
    ops = json.loads((tmp_path / "ops.json").read_text())
    for name, o in ops.items():
        assert not [k for k in o if k.startswith(("fma", "mad")) and k.endswith(("f32", "f64"))], (name, o)
        assert not [k for k in o if ("div" in k or "sqrt" in k) and ("approx" in k or "full" in k)], (name, o)
        assert not [k for k in o if k.endswith(".f64") and not k.startswith(("cvt", "st", "ld", "mov"))], (name, o)
        assert o.get("div.rn.f32", 0) > 0, (name, o)


# --------------------------------------------------------------------------
# CUDA (not run here: no GPU on the machine these tests were written on)
# --------------------------------------------------------------------------

cuda = pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")


@cuda
@pytest.mark.parametrize("key", list(RUNS))
def test_cuda_matches_oracle_and_interpreter(interpreted, key, monkeypatch):
    """The same tolerance against the oracle; and, the kernels being plain IEEE float32 arithmetic in
    the interpreter's order (no FMA, correctly rounded division and square root, no libdevice), the
    interpreter's bits."""
    import vsao_torch.kernels.peers_triton as pt

    runs, out = interpreted
    args = tuple(t.cuda() for t in runs[key][3])
    fn = getattr(pt, key.split("/")[0] + "_triton")
    got = fn(*args, RADIUS, tile=COVER, **RUNS[key]).cpu()
    depth, normals, K = case(key)
    _, frac, most = compare(got, oracle_raw(key.split("/")[0], depth, K, RADIUS, monkeypatch, normals=normals,
                                            **RUNS[key]))
    assert frac <= FLIP_FRACTION and most <= FLIP_MAX
    assert torch.equal(got.nan_to_num(7.0), out[key].nan_to_num(7.0))
    assert torch.equal(fn(*args, RADIUS, **RUNS[key]).cpu().nan_to_num(7.0), got.nan_to_num(7.0))


# --------------------------------------------------------------------------
# the subprocess side
# --------------------------------------------------------------------------

def _interpret_main(path_in, path_out):
    assert os.environ.get("TRITON_INTERPRET") == "1"
    import vsao_torch.kernels.peers_triton as pt

    assert pt.TILE == TILE, "update TILE here"
    out = {"triton imported by the import": "triton" in sys.modules}
    inp = torch.load(path_in)
    for key, (method, kw, tile, args) in inp["runs"].items():
        if method == "normals":
            out[key] = pt.oriented_normals_triton(*args, tile=tile)
        else:
            out[key] = getattr(pt, f"{method}_triton")(*args, inp["radius"], tile=tile, **kw)
    torch.save(out, path_out)


def _ptx_main(path_out):
    import vsao_torch.kernels.peers_triton as pt

    kernels = dict(zip(("surface", "ssao", "hbao", "gtao", "vbao"), pt._kernels()))
    ptr = {"depth_ptr": "*fp32", "nrm_ptr": "*fp32", "par_ptr": "*fp32", "surf_ptr": "*fp32"}
    tile = {"TILE_H": pt.TILE[0], "TILE_W": pt.TILE[1]}
    sl = {"ptab_ptr": "*fp32", "rtab_ptr": "*fp32", "bayer_ptr": "*i32", "out_ptr": "*fp64", "H": "i32", "W": "i32",
          "D": "i32", "S": "i32", "R": "fp32", "max_px": "fp32"}
    sigs = {
        "surface": ({**ptr, "H": "i32", "W": "i32"}, tile),
        "ssao": ({**ptr, "dtab_ptr": "*fp32", "ltab_ptr": "*fp32", "bayer_ptr": "*i32", "out_ptr": "*fp64",
                  "H": "i32", "W": "i32", "M": "i32", "R": "fp32"}, tile),
        "hbao": ({**ptr, **sl}, tile),
        "gtao": ({**ptr, **sl, "fall_r": "fp32"}, {**tile, "HARD": False}),
        "vbao": ({**ptr, **sl, "th": "fp32"}, tile),
    }
    ops = {}
    for name, (sig, consts) in sigs.items():
        sig = {**sig, **{k: "constexpr" for k in consts}}
        ops[name] = ptx_op_counts(kernels[name], sig, consts)
    with open(path_out, "w") as f:
        json.dump(ops, f)


if __name__ == "__main__":
    script_main(_interpret_main, _ptx_main)
