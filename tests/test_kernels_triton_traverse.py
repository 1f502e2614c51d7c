"""The Triton kernel of the exact traversals
(:mod:`vsao_torch.kernels.traverse_triton`: the column DDA and the column
pyramid, one kernel) against their torch oracles,
:func:`~vsao_torch.methods.vsao.march_voxels_dda_torch` and
:func:`~vsao_torch.methods.pyramid.march_voxels_pyramid_torch`:

- on CPU under the Triton interpreter (``TRITON_INTERPRET=1``, in a
  subprocess, as tests/test_kernels_triton.py and for the same reason), on
  small inputs: the interpreter's cost is per operation and iteration, and a
  ray's iterations grow with R in pixels;
- compiled for sm_90 without a GPU, checking in the PTX that no FMA is
  contracted, that divisions and square roots are the correctly rounded
  ones, and that the float32 kernel does no float64 arithmetic;
- on CUDA where a GPU exists: against the oracle on a 320 x 240 render,
  bitwise against the interpreter, and through ``voxel_ao`` against the CPU.

Tolerance of float32 compute against the float64 oracle, as for the step
march (tests/test_kernels_triton.py): a pixel's AO is k / M, and float32 can
only move a ray between blocked and open where a floor (a bin index, the
origin's column) lands on the other side of an integer or an exit comparison
flips at a cell corner. Measured with the numba float32 kernels (the same
float32 operation order but for FMA in the norms) on the first view of each
of the 16 suite scenes at 320 x 240, depth-only voxels: balanced rays, 0 of
869 k foreground pixels differ; accurate rays, 5 pixels, each by one ray; DDA
and pyramid alike. This kernel under the interpreter at 48 x 36, balanced
rays, both traversals: 0 pixels of the 16 scenes. Allowed: at most 0.1 % of
pixels, none by more than one ray. float64 compute differs from the oracle
only where torch is not plain IEEE (1 ulp in ``Tensor.norm``, MKL's sqrt):
asserted bitwise on these inputs.
"""
import importlib.util
import json
import os
import sys

import pytest
import torch

from triton_harness import ptx_op_counts, run_script, script_main

# The step march's cases and its float32 tolerance, shared (pytest puts tests/ on sys.path).
from test_kernels_triton import F32_MAX_FRACTION, F32_MAX_RAYS, assert_float32_close, cover, ray_changes, \
    scene_case


#: One worker runs the module: its interpreter fixture (one subprocess) is module-scoped.
pytestmark = [pytest.mark.skipif(importlib.util.find_spec("triton") is None, reason="triton not installed"),
              pytest.mark.xdist_group("test_kernels_triton_traverse")]

#: The kernel's default tile (as traverse_triton.TILE; not imported: that would import the package here).
TILE = (8, 16)
TRAVERSALS = ("dda", "pyramid")
#: A box and a thin pole on a floor seen from near floor height (the issue's contact shadow and thin
#: parts), through depth-only voxels and through mesh layers.
SCENES = ("grazing/depth", "grazing/mesh")


# --------------------------------------------------------------------------
# inputs (built here, in the pytest process; the subprocess only runs the kernel)
# --------------------------------------------------------------------------

def _random_case(seed, **kw):
    """:func:`vsao_torch.testing.random_march_case` (imported here, as the package: see TILE)."""
    from vsao_torch.testing import random_march_case

    return random_march_case(seed, **kw)


def _grazing_cases(W=24, H=18, radius=0.3, directions=3):
    """{name: case} of SCENES: depth-only voxels (0.5 R thick) and the mesh's solid voxels. 24 x 18: the
    interpreter's cost grows with a ray's iterations, i.e. with R in pixels (a third of 32 x 24's here)."""
    import numpy as np
    import trimesh
    from helpers import depth_and_mesh_voxels, slab

    from vsao_torch import Camera, look_at, render_gbuffer

    scene = trimesh.util.concatenate([slab(0.0, 8.0), trimesh.creation.box((0.4, 0.3, 0.4)).apply_translation(
        (-0.15, 0.15, -1.0)), trimesh.creation.cylinder(0.03, 0.6).apply_transform(
        trimesh.transformations.rotation_matrix(np.pi / 2, (1, 0, 0))).apply_translation((0.25, 0.3, -0.8))])
    cam = Camera.from_fov(W, H, 60, look_at((0.0, 0.1, -0.2), (0.0, 0.02, -1.2)), znear=0.01, zfar=100)
    gb = render_gbuffer(scene, cam)
    near, far, _, grids = depth_and_mesh_voxels(scene, cam, gb, radius)
    return {name: (vox, near, far, gb.depth, gb.normals, gb.K, radius, directions)
            for name, vox in zip(SCENES, grids)}


def _levels(case):
    """The flattened pyramid of a case's voxels, as ``methods.vsao.march_voxels`` builds it."""
    from vsao_torch.voxel.pyramid import build_pyramid, flatten_pyramid

    return flatten_pyramid(build_pyramid(case[0]))


def _runs():
    """{key: (case, traversal, dtype name, tile)} for the interpreter; key = name/traversal/dtype."""
    runs = {}

    def add(name, case, dtypes=("float32",), tile=None):
        for trav in TRAVERSALS:
            for dt in dtypes:
                runs[f"{name}/{trav}/{dt}"] = (case, trav, dt, tile or cover(case))

    for name, case in _grazing_cases().items():
        add(name, case)
    batch = _random_case(0, directions=3)  # 2 images, every kind of background and missing normal
    add("batch", batch, ("float32", "float64"))
    add("long", _random_case(4, B=1, H=9, W=9, directions=3, radius=40.0))  # behind the camera, off the image
    add("words", _random_case(2, B=1, H=6, W=8, bins=1024, directions=2, radius=3.0))  # spans of many words
    small = _random_case(1, B=1, H=5, W=9, bins=64, directions=2)
    for tile in (TILE, (4, 8)):  # the default, and tiles that do not divide 5 x 9
        add(f"tile{tile[0]}x{tile[1]}", small, tile=tile)
    add("empty", (torch.zeros_like(small[0]),) + small[1:])
    return runs




@pytest.fixture(scope="module")
def interpreted(tmp_path_factory):
    """(runs, {key: kernel output}) of every run under TRITON_INTERPRET=1."""
    d = tmp_path_factory.mktemp("traverse")
    runs = _runs()
    torch.save(runs, d / "in.pt")
    run_script(__file__, ["interpret", str(d / "in.pt"), str(d / "out.pt")], {"TRITON_INTERPRET": "1"})
    return runs, torch.load(d / "out.pt")


def _oracle(case, traversal):
    from vsao_torch.methods.pyramid import march_voxels_pyramid_torch
    from vsao_torch.methods.vsao import march_voxels_dda_torch

    return (march_voxels_dda_torch if traversal == "dda" else march_voxels_pyramid_torch)(*case)


def _assert_bitwise(got, want):
    from vsao_torch.testing import assert_same_ao

    assert_same_ao(got, want)


# --------------------------------------------------------------------------
# interpreter
# --------------------------------------------------------------------------

@pytest.mark.parametrize("traversal", TRAVERSALS)
@pytest.mark.parametrize("scene", SCENES)
def test_interpreter_matches_oracle_on_renders(interpreted, scene, traversal):
    runs, out = interpreted
    key = f"{scene}/{traversal}/float32"
    case = runs[key][0]
    want = _oracle(case, traversal)
    assert (want < 1).sum() >= 60  # the box's and the pole's contact shadows: rays do hit (78 of 432 pixels)
    assert_float32_close(out[key], want, case[7])


@pytest.mark.parametrize("traversal", TRAVERSALS)
def test_interpreter_matches_oracle_on_random_batch_and_background_is_nan(interpreted, traversal):
    runs, out = interpreted
    case = runs[f"batch/{traversal}/float32"][0]
    want = _oracle(case, traversal)
    got = out[f"batch/{traversal}/float32"]
    assert_float32_close(got, want, case[7])
    _assert_bitwise(out[f"batch/{traversal}/float64"], want)
    depth = case[3]
    background = ~(torch.isfinite(depth) & (depth > 0))
    assert background.any() and torch.isnan(got[background]).all() and not torch.isnan(got[~background]).any()


@pytest.mark.parametrize("traversal", TRAVERSALS)
@pytest.mark.parametrize("name", ["long", "words"])
def test_interpreter_long_rays_and_many_words(interpreted, name, traversal):
    """R = 40 (rays behind the camera, off the image, past either end of the
    bins) and 1024 bins at R = 3 (intervals over many of 32 words)."""
    runs, out = interpreted
    key = f"{name}/{traversal}/float32"
    case = runs[key][0]
    assert_float32_close(out[key], _oracle(case, traversal), case[7])


@pytest.mark.parametrize("traversal", TRAVERSALS)
def test_interpreter_tiles_do_not_change_the_result(interpreted, traversal):
    runs, out = interpreted
    a = out[f"tile{TILE[0]}x{TILE[1]}/{traversal}/float32"]
    _assert_bitwise(out[f"tile4x8/{traversal}/float32"], a)
    case = runs[f"tile4x8/{traversal}/float32"][0]
    assert_float32_close(a, _oracle(case, traversal), case[7])


@pytest.mark.parametrize("traversal", TRAVERSALS)
def test_interpreter_empty_voxels_give_one(interpreted, traversal):
    runs, out = interpreted
    got = out[f"empty/{traversal}/float32"]
    depth = runs[f"empty/{traversal}/float32"][0][3]
    fg = ~torch.isnan(got)
    assert fg.any() and torch.equal(fg, torch.isfinite(depth) & (depth > 0))
    assert torch.equal(got[fg], torch.ones_like(got[fg]))


def test_import_does_not_import_triton(interpreted):
    """Checked in the interpreter's fresh process, before its first launch."""
    assert interpreted[1]["triton imported by the import"] is False


# --------------------------------------------------------------------------
# the real compiler, without a GPU
# --------------------------------------------------------------------------

def test_compiles_for_sm90_with_ieee_divisions_and_no_fma(tmp_path):
    run_script(__file__, ["ptx", str(tmp_path / "ops.json")], {})
    ops = json.loads((tmp_path / "ops.json").read_text())
    assert set(ops) == {f"{t}/{dt}" for t in TRAVERSALS for dt in ("fp32", "fp64")}
    for key, o in ops.items():
        bits = key[-2:]
        assert not [k for k in o if k.startswith(("fma", "mad")) and k.endswith(("f32", "f64"))], o
        assert not [k for k in o if ("div" in k or "sqrt" in k or "rcp" in k) and ("approx" in k or "full" in k)], o
        assert o.get(f"div.rn.f{bits}", 0) > 10 and o.get(f"sqrt.rn.f{bits}", 0) > 0, o
        if bits == "32":  # float64 only for k / M, as the oracle: one division, no other float64 arithmetic
            f64 = {k: v for k, v in o.items() if k.endswith("f64") and not k.startswith("cvt")}
            assert f64 == {"div.rn.f64": 1}, f64


# --------------------------------------------------------------------------
# the Python side, without triton's launch
# --------------------------------------------------------------------------

def test_cuda_dispatch_lists_the_exact_traversals():
    from vsao_torch import kernels

    assert {"march", "march_dda", "march_pyramid"} <= set(kernels.CUDA_KERNELS)
    for name in ("march_dda", "march_pyramid"):
        assert kernels.available("cuda", name) == kernels.TRITON
        assert kernels.available("cpu", name) == (kernels.BACKEND == "numba")


@pytest.mark.skipif(os.environ.get("TRITON_INTERPRET") == "1", reason="CPU tensors are allowed under the interpreter")
def test_bad_arguments_are_named():
    from vsao_torch.kernels.traverse_triton import traverse_triton

    case = _random_case(0, H=4, W=4)
    with pytest.raises(ValueError, match="CUDA tensors"):
        traverse_triton(*case)
    with pytest.raises(TypeError, match="dtype"):
        traverse_triton(*case, dtype=torch.float16)
    with pytest.raises(ValueError, match="`traversal`"):
        traverse_triton(*case, traversal="steps")
    with pytest.raises(ValueError, match="needs `pyramid`"):
        traverse_triton(*case, traversal="pyramid")


# --------------------------------------------------------------------------
# CUDA
# --------------------------------------------------------------------------

cuda = pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")


def _to(x, device):
    return type(x)(t.to(device) if isinstance(t, torch.Tensor) else _to(t, device) if isinstance(t, tuple) else t
                   for t in x)


@cuda
@pytest.mark.parametrize("traversal", TRAVERSALS)
@pytest.mark.parametrize("preset", ["balanced", "accurate"])
def test_cuda_matches_oracle_320x240(preset, traversal):
    from vsao_torch.kernels.march_cpu import oriented_ao_numba
    from vsao_torch.kernels.traverse_triton import traverse_triton

    case = scene_case("floor_grazing", 320, 240, preset)[:8]
    levels = _levels(case)
    want = oriented_ao_numba(*case, 1, traversal=traversal, pyramid=levels)  # bitwise the oracle (test_march.py)
    got = traverse_triton(*_to(case, "cuda"), traversal=traversal, pyramid=_to(levels, "cuda")).cpu()
    assert_float32_close(got, want, case[7])
    got = traverse_triton(*_to(case, "cuda"), traversal=traversal, pyramid=_to(levels, "cuda"), dtype=torch.float64)
    frac, most = ray_changes(got.cpu(), want, case[7])
    assert most <= F32_MAX_RAYS and frac <= F32_MAX_FRACTION


@cuda
def test_cuda_equals_interpreter(interpreted):
    """The same IEEE operations in the same order: the same bits."""
    from vsao_torch.kernels.traverse_triton import traverse_triton

    runs, out = interpreted
    for key in ("batch/dda/float32", "batch/pyramid/float64", "grazing/mesh/pyramid/float32", "long/dda/float32",
                "words/pyramid/float32"):
        case, trav, dt, tile = runs[key]
        levels = _to(_levels(case), "cuda") if trav == "pyramid" else None
        for t in (tile, TILE):
            got = traverse_triton(*_to(case, "cuda"), traversal=trav, pyramid=levels, dtype=getattr(torch, dt),
                                  tile=t)
            _assert_bitwise(got.cpu(), out[key])


@cuda
@pytest.mark.parametrize("traversal", TRAVERSALS)
def test_cuda_voxel_ao_equals_cpu(traversal):
    """A whole frame through the public API, the pyramid's levels built on the device."""
    import dataclasses

    import vsao_torch as vs

    from vsao_torch.methods.vsao import oriented_ao

    mesh, cam = vs.demo_scene(160, 120)
    gb = vs.render_gbuffer(mesh, cam)
    preset = dataclasses.replace(vs.PRESETS["balanced"], traversal=traversal, blur=False)  # AO = k / M
    cpu = oriented_ao(gb.depth, gb.normals, gb.K, radius=1.0, config=preset)
    dev = oriented_ao(gb.depth.cuda(), gb.normals.cuda(), gb.K.cuda(), radius=1.0, config=preset)
    assert dev.device.type == "cuda" and dev.dtype == cpu.dtype
    rays = ((dev.cpu().double() - cpu.double()).abs() * preset.directions).round()  # background: 1 in both
    assert rays.max() <= F32_MAX_RAYS and (rays > 0).double().mean() <= F32_MAX_FRACTION


# --------------------------------------------------------------------------
# the subprocess side
# --------------------------------------------------------------------------

def _interpret_main(path_in, path_out):
    assert os.environ.get("TRITON_INTERPRET") == "1"
    from vsao_torch.kernels.traverse_triton import TILE as tile_now, traverse_triton

    assert tile_now == TILE, "update TILE here"
    out = {"triton imported by the import": "triton" in sys.modules}
    for key, (case, trav, dt, tile) in torch.load(path_in).items():
        out[key] = traverse_triton(*case, traversal=trav, pyramid=_levels(case) if trav == "pyramid" else None,
                                   dtype=getattr(torch, dt), tile=tile)
    torch.save(out, path_out)


def _ptx_main(path_out):
    import vsao_torch.kernels.traverse_triton as tt

    kernel = tt._kernel()
    ops = {}
    for trav in TRAVERSALS:
        for dt in ("fp32", "fp64"):
            sig = {"vox_ptr": "*i32", "tab_ptr": "*i32", "off_ptr": "*i64", "depth_ptr": "*fp32", "nrm_ptr": "*fp32",
                   "par_ptr": f"*{dt}", "dtab_ptr": f"*{dt}", "bayer_ptr": "*i32", "out_ptr": "*fp64", "H": "i32",
                   "W": "i32", "NW": "i32", "M": "i32", "L": "i32", "DT": "constexpr", "TILE_H": "constexpr",
                   "TILE_W": "constexpr", "PYRAMID": "constexpr", "CLAMP": "constexpr"}
            consts = {"DT": getattr(tt.tl, "float32" if dt == "fp32" else "float64"), "TILE_H": tt.TILE[0],
                      "TILE_W": tt.TILE[1], "PYRAMID": trav == "pyramid", "CLAMP": tt._INDEX_CLAMP}
            counts = ptx_op_counts(kernel, sig, consts)
            ops[f"{trav}/{dt}"] = counts
    with open(path_out, "w") as f:
        json.dump(ops, f)


if __name__ == "__main__":
    script_main(_interpret_main, _ptx_main)
