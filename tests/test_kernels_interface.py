"""The one kernel interface (:mod:`vsao_torch.kernels`): every ``kernels.X`` falls back to its
torch oracle by itself (``VSAO_KERNELS=torch``; ``torch.compile`` tracing), bitwise; the Triton
modules load no numba; the constants the oracles and kernels share have one source
(:mod:`vsao_torch.constants`); and the numba march's float32 compute against the float64 oracle."""
import functools
import io
import os
import subprocess
import sys
import tokenize
from pathlib import Path

import pytest
import torch

import vsao_torch as vs
from vsao_torch import constants, kernels
from vsao_torch.methods.poster import box_counts_torch
from vsao_torch.methods.screen import edge_aware_blur_torch
from vsao_torch.methods.vsao import march_voxels_torch
from vsao_torch.testing import assert_same_ao, random_march_case
from vsao_torch.voxel import depth_bins, fit_voxel_range, thickness_bins
from vsao_torch.voxel.mesh import voxelize_mesh_embree
from vsao_torch.voxel.pack import pack_bins_torch

PACKAGE = Path(vs.__file__).parent
needs_numba = pytest.mark.skipif(kernels.BACKEND != "numba", reason="numba kernels not installed")


def _inputs():
    """One small case for every stage: (march args, bin indices, bins, thickness, blur args)."""
    march = (*random_march_case(11, B=2, H=9, W=13), 5)
    vox, near, far, depth, normals, K, radius = march[:7]
    bins = vox.shape[1] * 32
    k = depth_bins(depth, near, far, bins)
    ao = march_voxels_torch(*march)
    return march, k, bins, thickness_bins(0.3, near, far, bins), (ao, depth, normals, radius)


def _every_stage(march, k, bins, t, blur):
    """Each kernels.X on the inputs (the box count with the poster's default window)."""
    out = {f"march/{tr}": kernels.march(*march, traversal=tr) for tr in ("steps", "dda", "pyramid")}
    out["pack_bins"] = kernels.pack_bins(k, bins, t)
    out["pack_bins/solid"] = kernels.pack_bins(k, bins, None)
    out["box_counts"] = kernels.box_counts(march[0], k, (7, 33))
    out["edge_aware_blur"] = kernels.edge_aware_blur(*blur)
    out["edge_aware_blur/float32"] = kernels.edge_aware_blur(blur[0].float(), *blur[1:])
    return out


def _oracles(march, k, bins, t, blur):
    out = {f"march/{tr}": march_voxels_torch(*march, traversal=tr) for tr in ("steps", "dda", "pyramid")}
    out["pack_bins"] = pack_bins_torch(k, bins, t)
    out["pack_bins/solid"] = pack_bins_torch(k, bins, None)
    out["box_counts"] = box_counts_torch(march[0], k, (7, 33))
    out["edge_aware_blur"] = edge_aware_blur_torch(*blur)
    out["edge_aware_blur/float32"] = edge_aware_blur_torch(blur[0].float(), *blur[1:])
    return out


def _assert_same(got, want):
    assert got.keys() == want.keys()
    for key in want:
        a, b = got[key], want[key]
        for x, y in zip(a, b) if isinstance(b, tuple) else [(a, b)]:
            assert x.dtype == y.dtype and x.shape == y.shape, key
            if x.is_floating_point():
                assert_same_ao(x, y)  # bitwise, NaN where NaN
            else:
                assert torch.equal(x, y), key


_FALLBACK = """
import sys, torch
sys.path.insert(0, {tests!r})
from vsao_torch import kernels
import test_kernels_interface as t
assert kernels.BACKEND == "torch" and not kernels.TRITON
assert all(kernels.backend(d, s) == "torch" for d in ("cpu", "cuda") for s in kernels.CUDA_KERNELS)
inp = torch.load({inp!r})
out = t._every_stage(*inp[:5])
import vsao_torch as vs
mesh, cam = vs.demo_scene(40, 30)
out["voxelize_mesh"] = kernels.voxelize_mesh(mesh, cam, *inp[5:8], True, 2)
torch.save(out, {out!r})
"""


def test_every_kernel_falls_back_to_its_oracle_with_vsao_kernels_torch(tmp_path):
    """VSAO_KERNELS=torch (in a fresh process: it is read at import): every kernels.X, called as the
    library calls it, gives its oracle's result bitwise; the mesh voxelizer is Embree's."""
    inp = _inputs()
    mesh, cam = vs.demo_scene(40, 30)
    gb = vs.render_gbuffer(mesh, cam)
    near, far, bins = fit_voxel_range(gb.depth, 1.0, 24)
    torch.save(inp + (near, far, bins), tmp_path / "in.pt")
    code = _FALLBACK.format(tests=str(Path(__file__).parent), inp=str(tmp_path / "in.pt"),
                            out=str(tmp_path / "out.pt"))
    subprocess.run([sys.executable, "-c", code], check=True, timeout=600,
                   env=dict(os.environ, VSAO_KERNELS="torch"))
    got = torch.load(tmp_path / "out.pt")
    want = _oracles(*inp)
    want["voxelize_mesh"] = voxelize_mesh_embree(mesh, cam, near, far, bins, True, thickness_bins=2)
    _assert_same(got, want)


def test_every_kernel_gives_torch_compile_its_oracle():
    """While dynamo traces (torch.compile), every kernels.X takes its torch oracle (dynamo cannot trace
    numba or Triton): the compiled function's result is the oracle's, bitwise. The blur and the
    packing are traced whole (fullgraph: a numba call would fail it)."""
    march, k, bins, t, blur = _inputs()
    assert torch.equal(torch.compile(kernels.pack_bins, backend="eager", fullgraph=True)(k, bins, 1),
                       pack_bins_torch(k, bins, 1))
    assert_same_ao(torch.compile(kernels.edge_aware_blur, backend="eager", fullgraph=True)(*blur),
                   edge_aware_blur_torch(*blur))
    for got, want in zip(torch.compile(kernels.box_counts, backend="eager")(march[0], k, (7, 33)),
                         box_counts_torch(march[0], k, (7, 33))):
        assert torch.equal(got, want)
    assert_same_ao(torch.compile(kernels.march, backend="eager")(*march), march_voxels_torch(*march))


@needs_numba
def test_every_kernel_is_its_oracle_on_cpu():
    """The numba kernels behind the same calls: bitwise the oracles (float32 blur input: the oracle)."""
    assert all(kernels.backend("cpu", s) == "numba" for s in kernels.CUDA_KERNELS)
    inp = _inputs()
    _assert_same(_every_stage(*inp), _oracles(*inp))


def test_triton_modules_load_no_numba():
    """What the Triton kernels share with the numba ones lives in kernels.shared and constants:
    importing every Triton module (and calling their host-side table builders) loads no numba."""
    code = ("import sys; import vsao_torch; from vsao_torch.kernels import march_triton, traverse_triton, "
            "meshvox_triton, blur_triton, pack_triton, poster_triton, triton_common, shared; "
            "import torch; triton_common.direction_tables(8, torch.float32, 'cpu'); march_triton._step_table(4, 1.0, "
            "torch.float32, 'cpu'); meshvox_triton.prepare_mesh(vsao_torch.demo_scene(8, 6)[0]); "
            "assert 'numba' not in sys.modules, 'numba loaded'; assert 'triton' not in sys.modules")
    subprocess.run([sys.executable, "-c", code], check=True, timeout=300)


# --------------------------------------------------------------------------
# one home for the shared constants
# --------------------------------------------------------------------------

def _numbers(path):
    """The number literals of a Python file (comments and strings left out), as (line, text)."""
    toks = tokenize.generate_tokens(io.StringIO(path.read_text()).readline)
    return [(tok.start[0], tok.string) for tok in toks if tok.type == tokenize.NUMBER]


def _code_files():
    return [p for p in PACKAGE.rglob("*.py") if p.parent.name in ("methods", "kernels", "voxel") or
            p.name == "geometry.py"]


def _value(text):
    try:
        return float(text)
    except ValueError:  # 0x.., 0b..
        return int(text, 0)


#: The files that share the normal and blur floors (elsewhere 1e-6, 1e-12, 1e-30 are other floors).
_FRAME_AND_BLUR = ("methods/screen.py", "kernels/march_cpu.py", "kernels/triton_common.py", "kernels/blur_cpu.py",
                   "kernels/blur_triton.py", "kernels/march_triton.py", "kernels/traverse_triton.py")


#: SSAO's depth bias (1 - 1e-9) is another number than IN_FRONT.
_NOT_SSAO = tuple(str(p.relative_to(PACKAGE)) for p in PACKAGE.rglob("*.py") if p.name != "ssao.py")


@pytest.mark.parametrize("literal,where", [("1.05", None), ("0.71", None), ("1e-9", _NOT_SSAO), ("1e-6", _FRAME_AND_BLUR),
                                           ("1e-30", _FRAME_AND_BLUR), ("1e-12", _FRAME_AND_BLUR)])
def test_lift_and_frame_constants_only_in_constants(literal, where):
    """The lift's coefficients (1.05 bins, 0.71 pixel) and IN_FRONT are written once, in
    vsao_torch/constants.py: methods/, kernels/, voxel/ and geometry.py name them; so are the normal's
    and the blur's floors in the oracles and kernels that share them."""
    files = [p for p in _code_files() if where is None or str(p.relative_to(PACKAGE)) in where]
    found = [f"{p.relative_to(PACKAGE)}:{line}" for p in files for line, text in _numbers(p)
             if _value(text) == float(literal)]
    assert not found, f"{literal} written outside constants.py: {found}"
    assert any(_value(text) == float(literal) for _, text in _numbers(PACKAGE / "constants.py"))


def test_bayer_golden_angle_and_step_span_only_in_constants():
    """The 4x4 dither ranks (any run of their first four values), the golden angle's formula and the
    64-bin step span: one definition each, in constants.py; the old names still import."""
    first_row = ["0", "8", "2", "10"]
    for p in _code_files():
        nums = [text for _, text in _numbers(p)]
        runs = [nums[i:i + 4] for i in range(len(nums) - 3)]
        assert first_row not in runs, f"BAYER4 written out in {p}"
        src = p.read_text()
        assert "sqrt(5)" not in src, f"the golden angle computed in {p}"
        assert "SPAN = 64" not in src, f"the step span defined in {p}"
    from vsao_torch.kernels import triton_common
    from vsao_torch.methods import screen, vsao

    assert screen.BAYER4 is constants.BAYER4 and screen.GOLDEN_ANGLE is constants.GOLDEN_ANGLE
    assert vsao.STEP_SPAN == constants.STEP_SPAN == 64
    assert vs.geometry.IN_FRONT is constants.IN_FRONT
    assert triton_common.BAYER4 == tuple(r for row in constants.BAYER4 for r in row)
    assert sorted(triton_common.BAYER4) == list(range(constants.BAYER_RANKS))


# --------------------------------------------------------------------------
# the numba march's float32 compute against the float64 oracle
# --------------------------------------------------------------------------

# The tolerance stated for float32 compute in tests/test_kernels_triton.py (see its docstring: float32
# moves a ray only where a floor lands on the other side of an integer): at most F32_MAX_FRACTION
# (0.1 %) of the foreground pixels differ, none by more than F32_MAX_RAYS (one) ray.
from test_kernels_triton import F32_MAX_FRACTION, F32_MAX_RAYS  # noqa: E402 (pytest puts tests/ on sys.path)


@functools.lru_cache(maxsize=1)
def _float32_cases():
    """Built once for the three traversals (no kernel writes its inputs). The demo at 64 x 48: 2490
    foreground pixels, none a ray apart in float32 (nor at 96 x 72)."""
    cases = [(f"random{seed}/{bins}", (*random_march_case(seed, bins=bins), 7)) for seed in (0, 1)
             for bins in (32, 1024)]
    mesh, cam = vs.demo_scene(64, 48)
    gb = vs.render_gbuffer(mesh, cam)
    for preset in ("balanced", "accurate"):
        p = vs.PRESETS[preset]
        near, far, bins = fit_voxel_range(gb.depth, 1.0, p.bins_per_radius)
        vox = vs.voxel.pack_bins(depth_bins(gb.depth, near, far, bins), bins, thickness_bins(0.5, near, far, bins))
        cases.append((f"demo/{preset}", (vox, near, far, gb.depth, gb.normals, gb.K, 1.0, p.directions, p.steps)))
    return cases


@needs_numba
@pytest.mark.parametrize("traversal", ["steps", "dda", "pyramid"])
def test_march_kernel_float32_compute_is_the_oracle_within_float32_tolerance(traversal):
    """``dtype=torch.float32`` (the same kernels, every constant cast to float32): NaN exactly on the
    background, every value k / M rounded to float32, and against the float64 oracle at most
    F32_MAX_FRACTION of the pixels one ray apart."""
    from vsao_torch.kernels.march_cpu import oriented_ao_numba
    from vsao_torch.voxel.pyramid import build_pyramid, flatten_pyramid, pyramid_levels

    for name, case in _float32_cases():
        vox = case[0]
        pyr = flatten_pyramid(build_pyramid(vox.contiguous(), pyramid_levels(*vox.shape[-2:]))) \
            if traversal == "pyramid" else None
        got = oriented_ao_numba(*case, dtype=torch.float32, traversal=traversal, pyramid=pyr)
        want = march_voxels_torch(*case, traversal=traversal)
        M = case[7]
        assert got.dtype == torch.float32 and got.shape == want.shape, name
        assert torch.equal(torch.isnan(got), torch.isnan(want)), f"{name}: background differs"
        fg = ~torch.isnan(want)
        k = (got[fg].double() * M).round()
        assert torch.equal(got[fg], (k / M).float()), f"{name}: a value is not k / M"
        rays = (k - (want[fg] * M).round()).abs()
        frac = float((rays > 0).double().mean()) if fg.any() else 0.0
        most = float(rays.max()) if rays.numel() else 0.0
        assert most <= F32_MAX_RAYS and frac <= F32_MAX_FRACTION, \
            f"{name}: {100 * frac:.3f} % of pixels differ, up to {most} rays"
