"""The Triton march kernel (:mod:`vsao_torch.kernels.march_triton`) against
the torch march, its oracle:

- on CPU under the Triton interpreter (``TRITON_INTERPRET=1``, in a
  subprocess: the variable must be set before triton is first imported, and
  this pytest process may have imported triton already, through
  torch._dynamo or render.py's preload), on small inputs;
- compiled for sm_90 without a GPU (triton's own frontend, LLVM and ptxas),
  checking in the PTX that no FMA is contracted and divisions and square
  roots are the correctly rounded ones, so that CUDA computes what the
  interpreter computes;
- on CUDA where a GPU exists: against the oracle on a 320x240 render, and
  bitwise against the interpreter's output.

Tolerance of float32 compute against the float64 oracle: a pixel's AO is
k / M, and float32 can only move a ray between blocked and open where the
``floor`` of one of its steps' column or bin indices lands on the other side
of an integer (or a lift/in-front comparison flips). With float32's relative
error of about 1e-7 per operation on arguments of up to a few hundred, that
is about one step in 10^5 to 10^6. Measured with the numba float32 kernel (the
same float32 operation order) on the first view of each of the 16 suite
scenes, balanced and accurate: 5 of 1.74 M foreground pixels differ at
320x240 (35 of 7.0 M at 640x480 before the lift's last change), each by one
ray; this kernel under the interpreter: no pixel of the 16 scenes at 48x36,
balanced. Allowed: at most 0.1 % of pixels, none by more than one ray.
float64 compute differs from the oracle only where torch is not plain IEEE
(FMA in ``Tensor.norm``, MKL's ``sqrt``; 1 ulp), which would need a floor
argument within ~1e-14 of an integer: it is asserted bitwise on these inputs.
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
              pytest.mark.xdist_group("test_kernels_triton")]

#: Ray changes allowed for float32 compute (see the module docstring).
F32_MAX_RAYS = 1
F32_MAX_FRACTION = 1e-3
#: The kernel's default tile (as march_triton.TILE; not imported: that would import the package here).
TILE = (8, 16)
SCENES = ("demo", "floor_grazing", "thin_chair")


# --------------------------------------------------------------------------
# inputs (built here, in the pytest process; the subprocess only runs the kernel)
# --------------------------------------------------------------------------

def _random_case(seed, steps=7, **kw):
    """:func:`vsao_torch.testing.random_march_case` with a step count."""
    from vsao_torch.testing import random_march_case  # imported here, as the package (see TILE)

    return (*random_march_case(seed, **kw), steps)


def scene_case(name, W=48, H=36, preset="balanced"):
    """A rendered view at preset settings, depth-only voxels (thickness 0.5 R)."""
    import vsao_torch as vs
    from vsao_torch.voxel import depth_bins, fit_voxel_range, pack_bins, thickness_bins

    if name == "demo":
        mesh, cam, radius = *vs.demo_scene(W, H), 1.0
    else:
        _, mesh, cams, radius = vs.scene_suite(W, H, names=[name])[0]
        cam = cams[0] if isinstance(cams, list) else cams
    gb = vs.render_gbuffer(mesh, cam)
    p = vs.PRESETS[preset]
    near, far, bins = fit_voxel_range(gb.depth, radius, p.bins_per_radius)
    vox = pack_bins(depth_bins(gb.depth, near, far, bins), bins, thickness_bins(0.5 * radius, near, far, bins))
    return (vox, near, far, gb.depth, gb.normals, gb.K, radius, p.directions, p.steps)


def _one(case, b):
    """Image b of a batched case."""
    vox, near, far, depth, normals, K = (t[b:b + 1] for t in case[:6])
    return (vox, near, far, depth, normals, K) + tuple(case[6:])


def cover(case):
    """The smallest tile covering the image: one program per image (the
    interpreter's cost is per operation per program)."""
    H, W = case[3].shape[-2:]
    return 1 << (H - 1).bit_length(), 1 << (W - 1).bit_length()


def _runs():
    """{key: (args, dtype name, tile)} for the interpreter."""
    runs = {}
    for name in SCENES:
        case = scene_case(name, preset="balanced" if name == "demo" else "fast")
        runs[f"{name}/float32"] = (case, "float32", cover(case))
        if name == "demo":
            runs[f"{name}/float64"] = (case[:7] + (6, 6), "float64", cover(case))
            runs["empty/float32"] = ((torch.zeros_like(case[0]),) + case[1:7] + (4, 4), "float32", cover(case))
    batch = _random_case(0, directions=4, steps=5)
    runs["batch/float32"] = (batch, "float32", cover(batch))
    runs["batch/float64"] = (batch, "float64", cover(batch))
    for b in range(2):
        runs[f"batch{b}/float32"] = (_one(batch, b), "float32", cover(batch))
    small = _random_case(1, B=1, H=5, W=9, bins=64, directions=2, steps=3)
    for tile in (TILE, (2, 4)):  # the default, and 3 x 3 tiles that do not divide 5 x 9
        runs[f"tile{tile[0]}x{tile[1]}/float32"] = (small, "float32", tile)
    for shape in ((1, 1), (1, 7), (7, 1), (9, 9)):  # radius 40: behind the camera, off the image, past the bins
        case = _random_case(3, B=1, H=shape[0], W=shape[1], directions=4, steps=4, radius=40.0)
        runs[f"long{shape[0]}x{shape[1]}/float32"] = (case, "float32", cover(case))
    return runs




@pytest.fixture(scope="module")
def interpreted(tmp_path_factory):
    """(runs, {key: kernel output}) of every run under TRITON_INTERPRET=1."""
    d = tmp_path_factory.mktemp("triton")
    runs = _runs()
    torch.save(runs, d / "in.pt")
    run_script(__file__, ["interpret", str(d / "in.pt"), str(d / "out.pt")], {"TRITON_INTERPRET": "1"})
    return runs, torch.load(d / "out.pt")


def _oracle(case):
    from vsao_torch.methods.vsao import march_voxels_torch

    return march_voxels_torch(*case)


def ray_changes(got, want, directions):
    """(fraction of foreground pixels that differ, most rays by which one differs); background must match."""
    assert got.shape == want.shape and got.dtype == want.dtype == torch.float64
    assert torch.equal(torch.isnan(got), torch.isnan(want)), "background (NaN) differs"
    fg = ~torch.isnan(want)
    rays = ((got - want)[fg].abs() * directions).round()
    return float((rays > 0).float().mean()) if fg.any() else 0.0, float(rays.max()) if fg.any() else 0.0


def assert_float32_close(got, want, directions):
    frac, most = ray_changes(got, want, directions)
    assert most <= F32_MAX_RAYS and frac <= F32_MAX_FRACTION, f"{100 * frac:.3f} % of pixels differ, up to {most} rays"
    # every value is still k / M exactly
    fg = ~torch.isnan(got)
    k = got[fg] * directions
    assert torch.equal(got[fg], k.round() / directions)


def _assert_bitwise(got, want):
    from vsao_torch.testing import assert_same_ao

    assert_same_ao(got, want)


# --------------------------------------------------------------------------
# interpreter
# --------------------------------------------------------------------------

@pytest.mark.parametrize("scene", SCENES)
def test_interpreter_matches_oracle_on_renders(interpreted, scene):
    """48 x 36: the demo scene at balanced settings (float64 at 6 x 6), the others at fast."""
    runs, out = interpreted
    case = runs[f"{scene}/float32"][0]
    assert_float32_close(out[f"{scene}/float32"], _oracle(case), case[7])
    if f"{scene}/float64" in runs:
        _assert_bitwise(out[f"{scene}/float64"], _oracle(runs[f"{scene}/float64"][0]))


def test_interpreter_matches_oracle_on_random_batch_and_background_is_nan(interpreted):
    runs, out = interpreted
    case = runs["batch/float32"][0]
    want = _oracle(case)
    assert_float32_close(out["batch/float32"], want, case[7])
    _assert_bitwise(out["batch/float64"], want)
    depth = case[3]
    background = ~(torch.isfinite(depth) & (depth > 0))
    assert background.any() and torch.isnan(out["batch/float32"][background]).all()
    assert not torch.isnan(out["batch/float32"][~background]).any()


def test_interpreter_batch_equals_one_by_one(interpreted):
    _, out = interpreted
    _assert_bitwise(out["batch/float32"], torch.cat([out["batch0/float32"], out["batch1/float32"]]))


def test_interpreter_empty_voxels_give_one(interpreted):
    runs, out = interpreted
    got = out["empty/float32"]
    fg = ~torch.isnan(got)
    assert fg.any() and torch.equal(got[fg], torch.ones_like(got[fg]))
    assert torch.equal(fg, torch.isfinite(runs["empty/float32"][0][3]) & (runs["empty/float32"][0][3] > 0))


def test_interpreter_tiles_do_not_change_the_result(interpreted):
    runs, out = interpreted
    a = out[f"tile{TILE[0]}x{TILE[1]}/float32"]
    _assert_bitwise(out["tile2x4/float32"], a)
    case = runs["tile2x4/float32"][0]
    assert_float32_close(a, _oracle(case), case[7])


@pytest.mark.parametrize("shape", ["1x1", "1x7", "7x1", "9x9"])
def test_interpreter_tiny_images_and_long_rays(interpreted, shape):
    runs, out = interpreted
    case = runs[f"long{shape}/float32"][0]
    assert_float32_close(out[f"long{shape}/float32"], _oracle(case), case[7])


# --------------------------------------------------------------------------
# the real compiler, without a GPU
# --------------------------------------------------------------------------

def test_compiles_for_sm90_with_ieee_divisions_and_no_fma(tmp_path):
    """Triton's frontend is stricter than the interpreter: the kernel must
    compile; and the PTX must hold what makes CUDA equal the interpreter."""
    run_script(__file__, ["ptx", str(tmp_path / "ops.json")], {})
    ops = json.loads((tmp_path / "ops.json").read_text())
    for dt in ("fp32", "fp64"):
        o = ops[dt]
        assert not [k for k in o if k.startswith(("fma", "mad")) and k.endswith(("f32", "f64"))], o
        assert not [k for k in o if ("div" in k or "sqrt" in k or "rcp" in k) and ("approx" in k or "full" in k)], o
        assert o.get(f"div.rn.f{dt[2:]}", 0) > 10 and o.get(f"sqrt.rn.f{dt[2:]}", 0) > 0


def test_import_does_not_import_triton(interpreted):
    """Checked in the interpreter's fresh process, before its first launch."""
    assert interpreted[1]["triton imported by the import"] is False


@pytest.mark.skipif(os.environ.get("TRITON_INTERPRET") == "1", reason="CPU tensors are allowed under the interpreter")
def test_cpu_tensors_need_the_interpreter():
    from vsao_torch.kernels.march_triton import march_triton

    with pytest.raises(ValueError, match="CUDA tensors"):
        march_triton(*_random_case(0, H=4, W=4))
    with pytest.raises(TypeError, match="dtype"):
        march_triton(*_random_case(0, H=4, W=4), dtype=torch.float16)


# --------------------------------------------------------------------------
# CUDA
# --------------------------------------------------------------------------

cuda = pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")


def _to(case, device):
    return tuple(t.to(device) if isinstance(t, torch.Tensor) else t for t in case)


@cuda
@pytest.mark.parametrize("preset", ["balanced", "accurate"])
def test_cuda_matches_oracle_320x240(preset):
    from vsao_torch.kernels.march_triton import march_triton

    case = scene_case("demo", 320, 240, preset)
    want = _oracle(case)
    assert_float32_close(march_triton(*_to(case, "cuda")).cpu(), want, case[7])
    frac, most = ray_changes(march_triton(*_to(case, "cuda"), dtype=torch.float64).cpu(), want, case[7])
    assert most <= F32_MAX_RAYS and frac <= F32_MAX_FRACTION


@cuda
def test_cuda_equals_interpreter(interpreted):
    """The same IEEE operations in the same order: the same bits."""
    from vsao_torch.kernels.march_triton import march_triton

    runs, out = interpreted
    for key in ("batch/float32", "batch/float64", "demo/float32", "demo/float64", "long9x9/float32"):
        case, dt, tile = runs[key]
        _assert_bitwise(march_triton(*_to(case, "cuda"), dtype=getattr(torch, dt), tile=tile).cpu(), out[key])
        _assert_bitwise(march_triton(*_to(case, "cuda"), dtype=getattr(torch, dt)).cpu(), out[key])


# --------------------------------------------------------------------------
# the subprocess side
# --------------------------------------------------------------------------

def _interpret_main(path_in, path_out):
    assert os.environ.get("TRITON_INTERPRET") == "1"
    from vsao_torch.kernels.march_triton import TILE as tile_now, march_triton

    assert tile_now == TILE, "update TILE here"
    out = {"triton imported by the import": "triton" in sys.modules}
    runs = torch.load(path_in)
    for key, (args, dt, tile) in runs.items():
        out[key] = march_triton(*args, dtype=getattr(torch, dt), tile=tile)
    torch.save(out, path_out)


def _ptx_main(path_out):
    import vsao_torch.kernels.march_triton as mt

    kernel = mt._kernel()
    ops = {}
    for dt in ("fp32", "fp64"):
        sig = {"vox_ptr": "*i32", "depth_ptr": "*fp32", "nrm_ptr": "*fp32", "par_ptr": f"*{dt}", "dtab_ptr": f"*{dt}",
               "tstab_ptr": f"*{dt}", "bayer_ptr": "*i32", "out_ptr": "*fp64", "H": "i32", "W": "i32", "NW": "i32",
               "M": "i32", "S": "i32", "DT": "constexpr", "TILE_H": "constexpr", "TILE_W": "constexpr",
               "SPAN": "constexpr"}
        consts = {"DT": getattr(mt.tl, "float32" if dt == "fp32" else "float64"), "TILE_H": mt.TILE[0],
                  "TILE_W": mt.TILE[1], "SPAN": 64}
        counts = ptx_op_counts(kernel, sig, consts)
        ops[dt] = counts
    with open(path_out, "w") as f:
        json.dump(ops, f)


if __name__ == "__main__":
    script_main(_interpret_main, _ptx_main)
