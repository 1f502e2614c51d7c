"""The Triton kernels of the stages around the march (packing, the poster's
box count, the edge-aware blur: ``vsao_torch.kernels.{pack,poster,blur}_triton``)
against their torch oracles:

- on CPU under the Triton interpreter (``TRITON_INTERPRET=1``, in one
  subprocess: the variable must be set before triton is first imported, and
  this pytest process may have imported triton already), on small inputs;
- compiled for sm_90 without a GPU (triton's frontend is stricter than the
  interpreter), checking in the PTX that the box count's SWAR popcount became
  ``popc`` and that the float32 blur does no float64 arithmetic;
- on CUDA where a GPU exists: each stage against the CPU kernel, and a whole
  ``voxel_ao`` frame on CUDA against the same frame on the CPU.

Packing and the box count are integer work: bitwise. The blur computes in
float32: its output, a weighted mean of AO values in [0, 1], moves by at most
about twice the largest relative error of a weight. Measured under the
interpreter on the 16 suite scenes at 48 x 36 and 160 x 120, each at R / 4,
R and 4 R of its radius (96 cases, balanced march output): at most 4.4e-7
(7.4 ulp of 1). On CUDA float32 ``exp`` and ``/`` are approximate PTX
(``ex2.approx``, ``div.full``: about 2 ulp more per weight; no FMA), so the
tolerance is 2e-6, 4.5x the measured bound. float64 compute differs from the
oracle only where torch's exp (MKL) and numpy's round differently (1 ulp):
1e-12.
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
              pytest.mark.xdist_group("test_kernels_triton_stages")]

#: Largest |kernel - oracle| of the float32 blur (see the module docstring).
BLUR_F32_ATOL = 2e-6
#: Of the float64 blur.
BLUR_F64_ATOL = 1e-12
#: As tests/test_kernels_triton.py: the float32 march changes at most this fraction of pixels, by one ray.
MARCH_F32_MAX_FRACTION = 1e-3


# --------------------------------------------------------------------------
# inputs (built here, in the pytest process; the subprocess only runs the kernels)
# --------------------------------------------------------------------------

def _render(name, W=48, H=36):
    """(GBuffer, radius) of the demo scene or a suite scene's first view."""
    import vsao_torch as vs

    if name == "demo":
        mesh, cam = vs.demo_scene(W, H)
        return vs.render_gbuffer(mesh, cam), 1.0
    _, mesh, cams, radius = vs.scene_suite(W, H, names=[name])[0]
    return vs.render_gbuffer(mesh, cams[0] if isinstance(cams, list) else cams), radius


def cover(H, W):
    """The smallest tile covering the image: one program per image (the
    interpreter's cost is per operation per program)."""
    return 1 << (H - 1).bit_length(), 1 << (W - 1).bit_length()


def _random_bins(seed, B, H, W, bins):
    """Bin indices in [-3, bins + 4]: background (-1 and other negatives) and past the last bin."""
    g = torch.Generator().manual_seed(seed)
    return torch.randint(-3, bins + 5, (B, 1, H, W), generator=g)


def _random_voxels(seed, k, bins, thickness=None):
    """Packed voxels of ``k`` (valid bins only) with about 30 % of the words' bits scrambled."""
    from vsao_torch.voxel.pack import pack_bins_torch

    g = torch.Generator().manual_seed(seed)
    vox = pack_bins_torch(k, bins, thickness)
    noise = torch.randint(-2 ** 31, 2 ** 31, vox.shape, generator=g, dtype=torch.int64).to(torch.int32)
    return vox ^ torch.where(torch.rand(vox.shape, generator=g) < 0.3, noise, torch.zeros_like(noise))


def _valid_bins(seed, B, H, W, bins, background=0.2):
    """Bin indices in [0, bins - 1], -1 on about ``background`` of the pixels (as depth_bins gives)."""
    g = torch.Generator().manual_seed(seed)
    k = torch.randint(0, bins, (B, 1, H, W), generator=g)
    return torch.where(torch.rand(k.shape, generator=g) < background, torch.full_like(k, -1), k)


def _random_blur_case(seed, B=2, H=9, W=11, radius=0.5):
    """AO k / 8 on random depths and normals, with the odd inputs the oracle
    has rules for: NaN and inf AO, zero and NaN normals on foreground, a NaN
    depth under finite AO."""
    g = torch.Generator().manual_seed(seed)
    depth = torch.rand(B, 1, H, W, generator=g) * 0.6 + 1
    normals = torch.nn.functional.normalize(torch.randn(B, 3, H, W, generator=g), dim=1)
    normals[:, 2] = normals[:, 2].abs()
    ao = (torch.randint(0, 9, (B, 1, H, W), generator=g) / 8).double()
    if H > 4 and W > 6:
        ao[0, 0, 0, :5] = float("nan")
        depth[0, 0, 0, :5] = 0
        ao[-1, 0, 2, 2] = float("inf")
        normals[0, :, 3, 3] = 0
        normals[-1, :, 4, 5] = float("nan")
        depth[-1, 0, 1, 6] = float("nan")
    return ao, depth, normals, radius


def _blur_scene_case(name, W=48, H=36):
    """(AO of the fast march, depth, normals, radius) of a render."""
    import vsao_torch as vs
    from vsao_torch.methods.vsao import march_voxels_torch
    from vsao_torch.voxel import depth_bins, fit_voxel_range, pack_bins, thickness_bins

    gb, radius = _render(name, W, H)
    p = vs.PRESETS["fast"]
    near, far, bins = fit_voxel_range(gb.depth, radius, p.bins_per_radius)
    vox = pack_bins(depth_bins(gb.depth, near, far, bins), bins, thickness_bins(0.5 * radius, near, far, bins))
    ao = march_voxels_torch(vox, near, far, gb.depth, gb.normals, gb.K, radius, p.directions, p.steps)
    return ao, gb.depth, gb.normals, radius


def _one(case, b):
    """Image b of a batched case (tensors sliced, the rest kept)."""
    return tuple(t[b:b + 1] if isinstance(t, torch.Tensor) and t.dim() == 4 else t for t in case)


def _runs():
    """{key: (stage, args, options)} for the interpreter; stage in pack / poster / blur."""
    from vsao_torch.voxel import depth_bins

    runs = {}
    # packing: (k, bins, thickness), option block
    for bins in (32, 128, 1024):
        k = _random_bins(bins, 2, 5, 7, bins)
        for th in (None, 1, 7, 2 ** 40):
            runs[f"pack/{bins}/{th}"] = ("pack", (k, bins, th), dict(block=16))  # 16 does not divide 35
    k = _random_bins(3, 3, 5, 7, 64)
    runs["pack/per_image"] = ("pack", (k, 64, torch.tensor([1, 9, 2 ** 40])), {})  # one thickness per image
    runs["pack/per_image/one"] = ("pack", (k, 64, torch.tensor([9])), {})
    g = torch.Generator().manual_seed(5)
    runs["pack/per_pixel"] = ("pack", (k, 64, torch.randint(1, 80, (3, 1, 5, 7), generator=g)), dict(block=16))
    for shape in ((1, 1), (1, 7), (7, 1)):
        runs[f"pack/tiny{shape[0]}x{shape[1]}"] = ("pack", (_random_bins(5, 1, *shape, 64), 64, 3), {})
    runs["pack/background"] = ("pack", (torch.full((2, 1, 4, 6), -1), 96, None), {})
    gb, _ = _render("demo")
    k_demo = depth_bins(gb.depth, 2.0, 9.0, 128)
    runs["pack/demo"] = ("pack", (k_demo, 128, 5), dict(block=2048))
    runs["pack/demo/solid"] = ("pack", (k_demo, 128, None), dict(block=2048))

    # box counts: (voxels, k, window), option tile
    from vsao_torch.voxel.pack import pack_bins_torch

    runs["poster/demo"] = ("poster", (pack_bins_torch(k_demo, 128, None), k_demo, (7, 33)), dict(tile=cover(36, 48)))
    for bins, window in ((32, (5, 65)), (32, (3, 5)), (64, (7, 33)), (128, (1, 1))):
        k = _valid_bins(bins, 2, 9, 11, bins)
        vox = _random_voxels(bins, k, bins, None if bins < 64 else 9)
        runs[f"poster/{bins}/{window[0]}x{window[1]}"] = ("poster", (vox, k, window), dict(tile=cover(9, 11)))
        if bins == 64:
            for b in range(2):
                runs[f"poster/{bins}/{window[0]}x{window[1]}/image{b}"] = (
                    "poster", (vox[b:b + 1], k[b:b + 1], window), dict(tile=cover(9, 11)))
            # tiles that do not divide 9 x 11 (a 3 x 5 window: the interpreter's cost is per program and neighbour)
            runs["poster/tiles/cover"] = ("poster", (vox, k, (3, 5)), dict(tile=cover(9, 11)))
            runs["poster/tiles/4x8"] = ("poster", (vox, k, (3, 5)), dict(tile=(4, 8)))
    for shape in ((1, 1), (1, 7), (7, 1)):
        k = _valid_bins(7, 1, *shape, 64, background=0.0)
        runs[f"poster/tiny{shape[0]}x{shape[1]}"] = ("poster", (_random_voxels(7, k, 64), k, (7, 33)), {})
    k = torch.full((1, 1, 6, 8), -1)
    runs["poster/background"] = ("poster", (_random_voxels(8, _valid_bins(8, 1, 6, 8, 64), 64), k, (7, 33)), {})

    # blur: (ao, depth, normals, radius), options dtype and tile
    for name in ("demo", "floor_grazing", "thin_chair"):
        ao, depth, normals, radius = _blur_scene_case(name)
        for r in (radius, radius / 4):
            for dt in ("float32", "float64"):
                runs[f"blur/{name}/{r:g}/{dt}"] = ("blur", (ao, depth, normals, r), dict(dtype=dt, tile=cover(36, 48)))
    case = _random_blur_case(0)
    for dt in ("float32", "float64"):
        runs[f"blur/random/{dt}"] = ("blur", case, dict(dtype=dt, tile=cover(9, 11)))
    for b in range(2):
        runs[f"blur/random/image{b}"] = ("blur", _one(case, b), dict(dtype="float32", tile=cover(9, 11)))
    runs["blur/random/tile4x8"] = ("blur", case, dict(dtype="float32", tile=(4, 8)))  # does not divide 9 x 11
    for shape in ((1, 1), (1, 7), (7, 1)):
        runs[f"blur/tiny{shape[0]}x{shape[1]}"] = ("blur", _random_blur_case(1, 1, *shape), dict(dtype="float32"))
    ao, depth, normals, radius = _random_blur_case(2, 1, 5, 7)
    runs["blur/background"] = ("blur", (torch.full_like(ao, float("nan")), depth, normals, radius), {})
    return runs




@pytest.fixture(scope="module")
def interpreted(tmp_path_factory):
    """(runs, {key: kernel output}) of every run under TRITON_INTERPRET=1."""
    d = tmp_path_factory.mktemp("triton_stages")
    runs = _runs()
    torch.save(runs, d / "in.pt")
    run_script(__file__, ["interpret", str(d / "in.pt"), str(d / "out.pt")], {"TRITON_INTERPRET": "1"})
    return runs, torch.load(d / "out.pt")


def _pack_oracle(k, bins, thickness):
    """pack_bins_torch; a thickness per image, image by image."""
    from vsao_torch.voxel.pack import pack_bins_torch

    if not isinstance(thickness, torch.Tensor) or thickness.dim() == 4:  # one number, or one per pixel
        return pack_bins_torch(k, bins, thickness)
    t = thickness.expand(k.shape[0])
    return torch.cat([pack_bins_torch(k[b:b + 1], bins, int(t[b])) for b in range(k.shape[0])])


def _oracle(stage, args):
    from vsao_torch.methods.poster import box_counts_torch
    from vsao_torch.methods.screen import edge_aware_blur_torch

    return {"pack": _pack_oracle, "poster": box_counts_torch, "blur": edge_aware_blur_torch}[stage](*args)


def _assert_equal(got, want):
    """Bitwise equal tensors (or tuples of them); NaN equals NaN."""
    got, want = (got, want) if isinstance(got, tuple) else ((got,), (want,))
    for g, w in zip(got, want):
        assert g.shape == w.shape and g.dtype == w.dtype, (g.shape, g.dtype, w.shape, w.dtype)
        if g.dtype.is_floating_point:
            assert torch.equal(torch.isnan(g), torch.isnan(w)), "NaN pixels differ"
            g, w = g.nan_to_num(0.0, posinf=1e300, neginf=-1e300), w.nan_to_num(0.0, posinf=1e300, neginf=-1e300)
        assert torch.equal(g, w), f"{int((g != w).sum())} of {w.numel()} values differ"


def _assert_blur_close(got, want, atol):
    """Same non-finite pixels (the oracle's NaN rules), finite ones within ``atol``."""
    assert got.shape == want.shape and got.dtype == want.dtype == torch.float64
    assert torch.equal(torch.isnan(got), torch.isnan(want)), "NaN pixels differ"
    assert torch.equal(torch.isinf(got), torch.isinf(want)) and torch.equal(got[torch.isinf(got)],
                                                                            want[torch.isinf(want)])
    fin = torch.isfinite(want)
    err = float((got - want)[fin].abs().max()) if fin.any() else 0.0
    assert err <= atol, f"blur differs by {err:.3g} > {atol:g}"
    return err


def _keys(runs, out, prefix):
    """The runs of ``prefix``; every one came back."""
    keys = [k for k in runs if k.startswith(prefix)]
    assert keys and all(k in out for k in keys)
    return keys


# --------------------------------------------------------------------------
# interpreter
# --------------------------------------------------------------------------

def test_pack_is_bitwise_the_oracle(interpreted):
    """Random bins (background, past the last bin), thicknesses 1 to 2^40 and solid, one per image,
    32 to 1024 bins, blocks that do not divide the image, 1-pixel-wide images, all background, a render."""
    runs, out = interpreted
    keys = _keys(runs, out, "pack/")
    for key in keys:
        _assert_equal(out[key], _oracle(*runs[key][:2]))
    assert not out["pack/background"].any()


def test_box_counts_are_bitwise_the_oracle(interpreted):
    """A render's solid voxels; scrambled voxels, windows past the last bin (32 bins, 65 deep) and 1 x 1;
    1-pixel-wide images; all background."""
    runs, out = interpreted
    keys = _keys(runs, out, "poster/")
    for key in keys:
        _assert_equal(out[key], _oracle(*runs[key][:2]))
    set_n, sampled = out["poster/demo"]
    assert (sampled > 0).any() and (set_n > 0).any()
    assert not out["poster/background"][0].any() and not out["poster/background"][1].any()


def test_box_counts_batch_and_tiles_do_not_change_the_result(interpreted):
    _, out = interpreted
    _assert_equal(out["poster/tiles/cover"], out["poster/tiles/4x8"])
    whole = out["poster/64/7x33"]
    parts = [out[f"poster/64/7x33/image{b}"] for b in range(2)]
    _assert_equal(whole, tuple(torch.cat([p[c] for p in parts]) for c in range(2)))


@pytest.mark.parametrize("scene", ["demo", "floor_grazing", "thin_chair"])
def test_blur_within_tolerance_on_renders(interpreted, scene):
    runs, out = interpreted
    for key in _keys(runs, out, f"blur/{scene}/"):
        atol = BLUR_F32_ATOL if key.endswith("float32") else BLUR_F64_ATOL
        err = _assert_blur_close(out[key], _oracle(*runs[key][:2]), atol)
        if key.endswith("float32"):
            assert err > 0, "float32 compute gave the float64 result: is the compute dtype float32?"


def test_blur_keeps_the_oracles_non_finite_rules(interpreted):
    """NaN and inf AO pass through; a NaN normal or depth under finite AO gives NaN where the oracle does."""
    runs, out = interpreted
    want = _oracle(*runs["blur/random/float32"][:2])
    assert torch.isnan(want).sum() > 5 and torch.isinf(want).any()  # the case exercises the rules
    _assert_blur_close(out["blur/random/float32"], want, BLUR_F32_ATOL)
    _assert_blur_close(out["blur/random/float64"], want, BLUR_F64_ATOL)
    assert torch.isnan(out["blur/background"]).all()
    for shape in ("1x1", "1x7", "7x1"):
        key = f"blur/tiny{shape}"
        _assert_blur_close(out[key], _oracle(*runs[key][:2]), BLUR_F32_ATOL)


def test_blur_batch_and_tiles_do_not_change_the_result(interpreted):
    _, out = interpreted
    whole = out["blur/random/float32"]
    _assert_equal(whole, out["blur/random/tile4x8"])
    _assert_equal(whole, torch.cat([out[f"blur/random/image{b}"] for b in range(2)]))


def test_import_does_not_import_triton(interpreted):
    """Checked in the interpreter's fresh process, before its first launch."""
    assert interpreted[1]["triton imported by the import"] is False


# --------------------------------------------------------------------------
# the real compiler, without a GPU; dispatch and argument checks
# --------------------------------------------------------------------------

def test_compiles_for_sm90(tmp_path):
    """Every kernel compiles to a cubin (also with the arguments that can be 1
    specialised, as Triton does at launch); the SWAR popcount is the popc
    instruction; the float32 blur does no float64 arithmetic (it reads and
    writes float64 AO only) and no FMA (as the interpreter: the ops in the
    same order, only exp and / approximate)."""
    run_script(__file__, ["ptx", str(tmp_path / "ops.json")], {})
    ops = json.loads((tmp_path / "ops.json").read_text())
    assert set(ops) == {"pack", "pack/solid", "poster", "blur_fp32", "blur_fp64", "pack/ones", "poster/ones",
                        "blur_fp32/ones"}
    assert ops["poster"].get("popc.b32", 0) > 0, ops["poster"]
    arith = ("add", "sub", "mul", "div", "fma", "ex2", "rcp", "sqrt", "neg")
    assert not [k for k in ops["blur_fp32"] if k.split(".")[0] in arith and k.endswith("f64")], ops["blur_fp32"]
    assert ops["blur_fp32"].get("ex2.approx.f32", 0) == 25  # one exp per tap: 25 taps, unrolled
    # no contraction: the interpreter's operations (float64's exp is libdevice's, FMAs inside)
    assert not [k for k in ops["blur_fp32"] if k.startswith(("fma", "mad")) and k.endswith(("f32", "f64"))]
    assert ops["blur_fp64"].get("div.rn.f64", 0) > 0


def test_dispatch_serves_cuda_with_triton():
    from vsao_torch import kernels

    for stage in kernels.CUDA_KERNELS:
        assert kernels.available("cuda", stage) == kernels.available("cuda:1", stage) == kernels.TRITON
        assert kernels.available("cpu", stage) == (kernels.BACKEND == "numba")
    assert set(kernels.CUDA_KERNELS) == {"march", "march_dda", "march_pyramid", "pack_bins", "box_counts",
                                         "edge_aware_blur", "voxelize_mesh", "ssao", "hbao", "gtao", "vbao"}
    assert not kernels.available("cuda", "a stage with no kernel")


@pytest.mark.skipif(os.environ.get("TRITON_INTERPRET") == "1", reason="CPU tensors are allowed under the interpreter")
def test_cpu_tensors_need_the_interpreter():
    from vsao_torch.kernels.blur_triton import edge_aware_blur_triton
    from vsao_torch.kernels.pack_triton import pack_bins_triton
    from vsao_torch.kernels.poster_triton import box_counts_triton

    k = _valid_bins(0, 1, 3, 4, 32)
    with pytest.raises(ValueError, match="CUDA tensors"):
        pack_bins_triton(k, 32, 1)
    with pytest.raises(ValueError, match="CUDA tensors"):
        box_counts_triton(_random_voxels(0, k, 32), k, (3, 5))
    case = _random_blur_case(0, 1, 3, 4)
    with pytest.raises(ValueError, match="CUDA tensors"):
        edge_aware_blur_triton(*case)
    with pytest.raises(TypeError, match="dtype"):
        edge_aware_blur_triton(*case, dtype=torch.float16)
    with pytest.raises(ValueError, match="float64"):
        edge_aware_blur_triton(case[0].float(), *case[1:])
    with pytest.raises(ValueError, match="bins_idx"):
        box_counts_triton(_random_voxels(0, k, 32), k[:, :, :2], (3, 5))


# --------------------------------------------------------------------------
# CUDA
# --------------------------------------------------------------------------

cuda = pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")


def _to(args, device):
    return tuple(t.to(device) if isinstance(t, torch.Tensor) else t for t in args)


@cuda
def test_cuda_stages_match_the_cpu_kernels():
    """320 x 240 render and the interpreter's random cases: packing and box
    counts bitwise the CPU, the blur within its float32 tolerance."""
    from vsao_torch import kernels
    from vsao_torch.methods.poster import box_counts_torch
    from vsao_torch.methods.screen import edge_aware_blur
    from vsao_torch.voxel import depth_bins, pack_bins

    ao, depth, normals, radius = _blur_scene_case("demo", 320, 240)
    k = depth_bins(depth, 2.0, 9.0, 128)
    for th in (None, 1, 40):
        _assert_equal(kernels.pack_bins(k.cuda(), 128, th).cpu(), pack_bins(k, 128, th))
    vox = pack_bins(k, 128, None)
    _assert_equal(tuple(t.cpu() for t in kernels.box_counts(vox.cuda(), k.cuda(), (7, 33))),
                  box_counts_torch(vox, k, (7, 33)))
    for r in (radius, radius / 4):
        _assert_blur_close(kernels.edge_aware_blur(*_to((ao, depth, normals), "cuda"), r).cpu(),
                           edge_aware_blur(ao, depth, normals, r), BLUR_F32_ATOL)
    fns = {"pack": kernels.pack_bins, "poster": kernels.box_counts}
    for stage, args, opts in _runs().values():
        if stage == "blur":
            if opts.get("dtype") == "float32":
                _assert_blur_close(kernels.edge_aware_blur(*_to(args, "cuda")).cpu(), _oracle(stage, args),
                                   BLUR_F32_ATOL)
            continue
        got = fns[stage](*_to(args, "cuda"))
        _assert_equal(tuple(t.cpu() for t in got) if stage == "poster" else got.cpu(), _oracle(stage, args))


@cuda
@pytest.mark.parametrize("preset", ["poster", "balanced"])
def test_cuda_voxel_ao_frame_matches_cpu(preset):
    """The whole frame on CUDA (range fit, packing, march or box count, blur)
    against the CPU: the box count is exact; the float32 march moves at most
    0.1 % of pixels by one ray (1 / M), the blur (a weighted mean) spreads
    each such change over its 5 x 5 window by at most that ray, and adds its
    own float32 error (plus the float32 output's rounding: 2 x its tolerance)."""
    import vsao_torch as vs

    gb, radius = _render("demo", 320, 240)
    want = vs.voxel_ao(gb.depth, gb.normals, gb.K, radius=radius, preset=preset)
    got = vs.voxel_ao(*_to((gb.depth, gb.normals, gb.K), "cuda"), radius=radius, preset=preset).cpu()
    assert got.dtype == want.dtype
    diff = (got.double() - want.double()).abs()
    if preset == "poster":
        assert torch.equal(got, want)
        return
    one_ray = 1 / vs.PRESETS[preset].directions
    assert float(diff.max()) <= one_ray + 2 * BLUR_F32_ATOL
    assert float((diff > 2 * BLUR_F32_ATOL).double().mean()) <= 25 * MARCH_F32_MAX_FRACTION


# --------------------------------------------------------------------------
# the subprocess side
# --------------------------------------------------------------------------

def _interpret_main(path_in, path_out):
    assert os.environ.get("TRITON_INTERPRET") == "1"
    from vsao_torch.kernels.blur_triton import edge_aware_blur_triton
    from vsao_torch.kernels.pack_triton import pack_bins_triton
    from vsao_torch.kernels.poster_triton import box_counts_triton

    out = {"triton imported by the import": "triton" in sys.modules}
    fns = {"pack": pack_bins_triton, "poster": box_counts_triton, "blur": edge_aware_blur_triton}
    for key, (stage, args, opts) in torch.load(path_in).items():
        opts = {k: getattr(torch, v) if k == "dtype" else v for k, v in opts.items()}
        out[key] = fns[stage](*args, **opts)
    torch.save(out, path_out)


def _ptx_main(path_out):
    import vsao_torch.kernels.blur_triton as bl
    import vsao_torch.kernels.pack_triton as pk
    import vsao_torch.kernels.poster_triton as po

    jobs = {
        "pack": (pk._kernel(), {"k_ptr": "*i64", "t_ptr": "*i64", "out_ptr": "*i32", "HW": "i32", "NW": "i32",
                                "BINS": "i32", "T_IMAGE": "i32", "T_PIXEL": "i32", "SOLID": "constexpr",
                                "BLOCK": "constexpr"},
                 {"SOLID": False, "BLOCK": pk.BLOCK}),
        "poster": (po._kernel(), {"vox_ptr": "*i32", "k_ptr": "*i64", "set_ptr": "*i64", "sampled_ptr": "*i64",
                                  "H": "i32", "W": "i32", "NW": "i32", "P": "i32", "D": "i32", "NT": "constexpr",
                                  "TILE_H": "constexpr", "TILE_W": "constexpr"},
                   {"NT": 2, "TILE_H": po.TILE[0], "TILE_W": po.TILE[1]}),
    }
    for dt in ("fp32", "fp64"):
        jobs[f"blur_{dt}"] = (bl._kernel(), {"ao_ptr": "*fp64", "z_ptr": "*fp32", "n_ptr": "*fp32",
                                             "sigma_ptr": f"*{dt}", "out_ptr": "*fp64", "H": "i32", "W": "i32",
                                             "DT": "constexpr", "TILE_H": "constexpr", "TILE_W": "constexpr"},
                              {"DT": getattr(bl.tl, "float32" if dt == "fp32" else "float64"),
                               "TILE_H": bl.TILE[0], "TILE_W": bl.TILE[1]})
    # Triton makes an int argument equal to 1 a constexpr (1-pixel images, 32 bins, a 1 x 1 x 1 window):
    # the kernels must compile that way too.
    ones = {"pack": ("HW", "NW", "T_IMAGE", "T_PIXEL"), "poster": ("H", "W", "NW", "P", "D"), "blur_fp32": ("H", "W")}
    for name, names in ones.items():
        kernel, sig, consts = jobs[name]
        jobs[f"{name}/ones"] = (kernel, {**sig, **{n: "constexpr" for n in names}},
                                {**consts, **{n: 1 for n in names}})
    jobs["pack/solid"] = (jobs["pack"][0], jobs["pack"][1], {**jobs["pack"][2], "SOLID": True})
    ops = {}
    for name, (kernel, sig, consts) in jobs.items():
        counts = ptx_op_counts(kernel, sig, consts)
        ops[name] = counts
    with open(path_out, "w") as f:
        json.dump(ops, f)


if __name__ == "__main__":
    script_main(_interpret_main, _ptx_main)
