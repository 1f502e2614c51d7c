"""The Triton mesh voxelizer (:mod:`vsao_torch.kernels.meshvox_triton`)
against the numba one (:func:`vsao_torch.kernels.meshvox_cpu.voxelize_mesh_raster`,
itself tested against Embree multi-hit in tests/test_kernels.py):

- on CPU under the Triton interpreter (``TRITON_INTERPRET=1``, in one
  subprocess, as tests/test_kernels_triton.py runs the march: the variable
  must be set before triton is first imported), on small meshes at 24 x 18:
  a box standing on a floor slab (coincident faces), a floating icosphere,
  an open bowl (a non-watertight shell: entries with no exit), a grazing
  view of the floor, 12 stacked slabs (24 crossings per pixel: past the
  list capacity and past ``max_layers``);
- compiled for sm_90 without a GPU (triton's frontend is stricter than the
  interpreter), checking in the PTX that no FMA is contracted and that the
  float64 divisions are the IEEE ones;
- on CUDA where a GPU exists: suite scenes against the CPU kernel, and
  bitwise against the interpreter's output.

``dtype=torch.float64`` does the CPU kernel's float64 operations in its
order: bitwise. ``torch.float32`` tests coverage in float32 (depths,
sorting and bins stay float64), so a pixel centre within float32's rounding
of an edge can fall to the neighbouring triangle (a crossing of the same
surface, nearly the same depth) or, at a mesh's outline, in or out. Measured
under the interpreter on the 16 suite scenes, their 3 views batched, at
64 x 48, balanced settings (fitted range, solid, the preset's thickness):
float64 bitwise on all 48 views (samurai_monastery and kiva_shelf past the
capacity), float32 0 of 147,456 columns different. Allowed: at most
F32_MAX_FRACTION of the columns differ, and every differing bin lies
within one bin of a crossing of that pixel's ray (float64).
"""
import importlib.util
import json
import os
import sys

import numpy as np
import pytest
import torch

from triton_harness import ptx_op_counts, run_script, script_main


#: One worker runs the module: its interpreter fixture (one subprocess) is module-scoped.
pytestmark = [pytest.mark.skipif(importlib.util.find_spec("triton") is None, reason="triton not installed"),
              pytest.mark.xdist_group("test_kernels_triton_meshvox")]

#: Fraction of pixel columns float32 coverage may change (see the module docstring; measured 0).
F32_MAX_FRACTION = 1e-3
#: Image size of the interpreter's cases (its cost is per operation per program).
SIZE = (24, 18)
#: One program per image in the interpreter: every box pixel and pixel of a case in one block.
FEW_PROGRAMS = dict(programs=1, block=4096, resolve_block=512)


# --------------------------------------------------------------------------
# inputs (built here, in the pytest process; the subprocess only runs the kernel)
# --------------------------------------------------------------------------

def _meshes():
    """{name: (vertices float64, faces int64)} of the test meshes."""
    import trimesh

    def box(extents, centre):
        return trimesh.creation.box(extents, trimesh.transformations.translation_matrix(centre))

    floor = box((6, 0.1, 6), (0, -0.05, 0))  # its top face is y = 0
    cube = box((1, 1, 1), (0, 0.5, 0))  # standing on it: its bottom face coincides with the floor's top
    ball = trimesh.creation.icosphere(2, radius=0.5).apply_translation((1.2, 0.9, -0.3))
    bowl = trimesh.creation.icosphere(2, radius=0.6)
    bowl.update_faces(bowl.triangles_center[:, 1] < 0.2)  # the top cut off: open
    bowl.apply_translation((-1.3, 0.65, 0.5))
    scene = trimesh.util.concatenate([floor, cube, ball, bowl])
    slabs = trimesh.util.concatenate([box((2, 2, 0.02), (0, 0, -1.0 - 0.05 * k)) for k in range(12)])
    return {name: (np.asarray(m.vertices, np.float64), np.asarray(m.faces, np.int64))
            for name, m in (("scene", scene), ("bowl", bowl), ("slabs", slabs))}


def _trimesh(arrays):
    import trimesh

    return trimesh.Trimesh(*arrays, process=False)


def _cameras():
    from vsao_torch import Camera, look_at

    W, H = SIZE
    return {
        "oblique": Camera.from_fov(W, H, 55, look_at((2.6, 2.2, 3.4), (0, 0.4, 0)), znear=0.05, zfar=50),
        "grazing": Camera.from_fov(W, H, 55, look_at((0.4, 0.12, 4.5), (0, 0.3, 0)), znear=0.05, zfar=50),
        "slabs": Camera.from_fov(8, 6, 40, look_at((0, 0, 1.0), (0, 0, -1)), znear=0.1, zfar=10),
        "away": Camera.from_fov(W, H, 55, look_at((0, 1, 5), (0, 1, 10)), znear=0.05, zfar=50),
    }


def _runs():
    """{key: (mesh name, camera names, kwargs of voxelize_mesh_raster)}; every key runs in float64 and float32."""
    both = ["oblique", "grazing"]
    near, far = torch.tensor([2.5, 1.5], dtype=torch.float64), torch.tensor([7.5, 9.0], dtype=torch.float64)
    base = dict(near=near, far=far, bins=128)
    return {
        "scene/solid": ("scene", both, dict(base, solid=True, thickness=3)),
        "scene/open": ("scene", both, dict(base, bins=64, solid=False, thickness=1)),
        "scene/entry": ("scene", both, dict(base, solid=True, thickness=2, coincident="entry", max_layers=2)),
        "scene/exit": ("scene", both, dict(base, solid=True, thickness=2, coincident="exit")),
        # near in the middle of the scene, far in front of its back: bins below 0 and past the last
        "scene/clipped": ("scene", ["oblique"], dict(near=4.0, far=5.0, bins=32, solid=True, thickness=40)),
        "bowl": ("bowl", both, dict(base, solid=True, thickness=5)),
        "slabs/solid": ("slabs", ["slabs"], dict(near=1.5, far=4.5, bins=1024, solid=True, thickness=1,
                                                 max_layers=20)),
        "slabs/open": ("slabs", ["slabs"], dict(near=1.5, far=4.5, bins=1024, solid=False, thickness=2,
                                                max_layers=7)),
        "away": ("scene", ["away"], dict(near=1.0, far=9.0, bins=64, solid=True)),
    }




@pytest.fixture(scope="module")
def interpreted(tmp_path_factory):
    """{key/dtype: voxels} of every run under TRITON_INTERPRET=1, and the checks made there."""
    d = tmp_path_factory.mktemp("meshvox")
    cams = {k: c.to_dict() for k, c in _cameras().items()}
    meshes = {k: tuple(torch.from_numpy(a) for a in v) for k, v in _meshes().items()}
    torch.save({"meshes": meshes, "cameras": cams, "runs": _runs()}, d / "in.pt")
    run_script(__file__, ["interpret", str(d / "in.pt"), str(d / "out.pt")], {"TRITON_INTERPRET": "1"})
    return torch.load(d / "out.pt")


def _case(key):
    mesh, cam_names, kw = _runs()[key]
    cams = _cameras()
    return _trimesh(_meshes()[mesh]), [cams[c] for c in cam_names], kw


def _cpu(key):
    from vsao_torch.kernels.meshvox_cpu import voxelize_mesh_raster

    mesh, cams, kw = _case(key)
    return voxelize_mesh_raster(mesh, cams, **kw)


def _far_bins(got, want, mesh, cams, near, far, bins):
    """Differing bins of ``got`` and ``want`` more than one bin from every crossing of their pixel's ray."""
    from vsao_torch.kernels.meshvox_cpu import crossing_lists
    from vsao_torch.voxel import unpack_voxels

    B = len(cams)
    near = torch.as_tensor(near, dtype=torch.float64).reshape(-1).expand(B)
    far = torch.as_tensor(far, dtype=torch.float64).reshape(-1).expand(B)
    diff = (unpack_voxels(got) != unpack_voxels(want)).numpy()  # (B, bins, H, W)
    bad = 0
    for b, cam in enumerate(cams):
        start, depth, _, _ = crossing_lists(mesh, cam)
        k = np.floor((depth - float(near[b])) / (float(far[b]) - float(near[b])) * bins)
        for i, j in zip(*np.nonzero(diff[b].any(0))):
            ks = k[start[i * cam.width + j]:start[i * cam.width + j + 1]]
            for bit in np.flatnonzero(diff[b, :, i, j]):
                bad += not len(ks) or np.abs(ks - bit).min() > 1
    return bad


def _max_crossings(mesh_name):
    """The most crossings on one pixel ray among the runs of a mesh (the CPU kernel's lists)."""
    from vsao_torch.kernels.meshvox_cpu import crossing_lists

    mesh, cams = _trimesh(_meshes()[mesh_name]), _cameras()
    names = {n for m, ns, _ in _runs().values() if m == mesh_name for n in ns}
    return max(int(np.diff(crossing_lists(mesh, cams[n])[0]).max()) for n in names)


def _columns_differ(a, b):
    return (a != b).any(1).float().mean().item()


# --------------------------------------------------------------------------
# interpreter
# --------------------------------------------------------------------------

@pytest.mark.parametrize("key", list(_runs()))
def test_interpreter_float64_is_bitwise_the_cpu_kernel(interpreted, key):
    want = _cpu(key)
    got = interpreted[f"{key}/float64"]
    assert got.dtype == torch.int32 and got.shape == want.shape
    assert torch.equal(got, want), f"{_columns_differ(got, want):.4f} of the columns differ"


@pytest.mark.parametrize("key", list(_runs()))
def test_interpreter_float32_coverage_within_tolerance(interpreted, key):
    want = _cpu(key)
    got = interpreted[f"{key}/float32"]
    assert got.dtype == torch.int32 and got.shape == want.shape
    assert _columns_differ(got, want) <= F32_MAX_FRACTION
    mesh, cams, kw = _case(key)
    assert _far_bins(got, want, mesh, cams, kw["near"], kw["far"], kw["bins"]) == 0


def test_cases_cover_what_they_claim(interpreted):
    """The inputs exercise the paths named in the module docstring."""
    from vsao_torch.voxel import unpack_voxels

    assert _max_crossings("slabs") == 24 > interpreted["capacity"]  # past the default capacity
    assert _max_crossings("scene") >= 4
    solid = unpack_voxels(_cpu("slabs/solid"))
    col = solid[0, :, 3, 4].long()  # the centre pixel: the nearest 10 of the 12 slabs (max_layers 20), each
    assert int(col[0]) + int(((col[1:] == 1) & (col[:-1] == 0)).sum()) == 10  # filled, none bridged
    assert interpreted["away/float64"].eq(0).all()
    for key in ("scene/solid", "scene/open", "bowl", "scene/clipped"):
        assert interpreted[f"{key}/float64"].ne(0).any()


def test_overflow_reruns_with_room_for_every_crossing_and_the_mesh_remembers(interpreted):
    """Starting from 2 slots per pixel: the same bits, and the DeviceMesh's
    capacity becomes the most crossings any pixel had."""
    assert torch.equal(interpreted["capacity 2/scene/solid"], interpreted["scene/solid/float64"])
    assert interpreted["learned capacity/scene"] == max(interpreted["capacity"], _max_crossings("scene"))
    assert interpreted["learned capacity/slabs"] == 24


def test_programs_and_blocks_change_no_bit(interpreted):
    """Other raster strides, blocks and resolve blocks (so other orders of the atomic appends)."""
    assert torch.equal(interpreted["strided/scene/solid"], interpreted["scene/solid/float64"])
    assert torch.equal(interpreted["strided/scene/open"], interpreted["scene/open/float32"])


def test_batch_equals_one_by_one(interpreted):
    got = interpreted["scene/solid/float64"]
    assert torch.equal(torch.cat([interpreted["one0/scene/solid"], interpreted["one1/scene/solid"]]), got)


def test_import_does_not_import_triton(interpreted):
    """Checked in the interpreter's fresh process, before its first launch."""
    assert interpreted["triton imported by the import"] is False


@pytest.mark.skipif(os.environ.get("TRITON_INTERPRET") == "1", reason="CPU tensors are allowed under the interpreter")
def test_arguments_are_checked_before_triton_loads():
    from vsao_torch.kernels.meshvox_triton import voxelize_mesh_raster

    mesh, cams, kw = _case("scene/solid")
    with pytest.raises(ValueError, match="CUDA device"):
        voxelize_mesh_raster(mesh, cams, **kw)  # near is a CPU tensor: computes on the CPU
    with pytest.raises(TypeError, match="dtype"):
        voxelize_mesh_raster(mesh, cams, **kw, dtype=torch.float16)
    with pytest.raises(ValueError, match="coincident"):
        voxelize_mesh_raster(mesh, cams, **dict(kw, coincident="first"))
    with pytest.raises(ValueError, match="resolve_block"):
        voxelize_mesh_raster(mesh, cams, **kw, resolve_block=96)


# --------------------------------------------------------------------------
# the real compiler, without a GPU
# --------------------------------------------------------------------------

def test_compiles_for_sm90_with_ieee_divisions_and_no_fma(tmp_path):
    run_script(__file__, ["ptx", str(tmp_path / "ops.json")], {})
    ops = json.loads((tmp_path / "ops.json").read_text())
    for name, o in ops.items():
        assert not [k for k in o if k.startswith(("fma", "mad")) and k.endswith(("f32", "f64"))], (name, o)
        assert not [k for k in o if ("div" in k or "rcp" in k) and ("approx" in k or "full" in k)], (name, o)
        assert o.get("div.rn.f64", 0) > 0, (name, o)
    assert any(k.startswith("atom.global") and k.endswith(".add.u32") for k in ops["raster/fp32"]), ops["raster/fp32"]


# --------------------------------------------------------------------------
# CUDA
# --------------------------------------------------------------------------

cuda = pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")


@cuda
@pytest.mark.parametrize("scene", ["stairs", "sphere_on_plane", "kiva_shelf", "floor_grazing", "terrain_scan"])
def test_cuda_matches_cpu_kernel_on_suite_scenes(scene):
    """160 x 120, the three views batched, balanced settings (kiva_shelf: 38 crossings on a pixel, past CAPACITY)."""
    import vsao_torch as vs
    from vsao_torch.kernels.meshvox_cpu import voxelize_mesh_raster as cpu
    from vsao_torch.kernels.meshvox_triton import device_mesh, voxelize_mesh_raster
    from vsao_torch.voxel import fit_voxel_range, thickness_bins

    _, mesh, cams, radius = vs.scene_suite(160, 120, names=[scene])[0]
    gb = vs.render_gbuffer(mesh, cams)
    p = vs.PRESETS["balanced"]
    near, far, bins = fit_voxel_range(gb.depth, radius, p.bins_per_radius, by_image=True)
    dm = device_mesh(mesh, "cuda")
    for i in range(len(cams)):  # one bin count per call, as mesh_voxel_ao groups them
        kw = dict(bins=bins[i], solid=True, thickness=thickness_bins(p.thickness_per_radius * radius, near[i:i + 1],
                                                                      far[i:i + 1], bins[i]))
        want = cpu(mesh, cams[i:i + 1], near[i:i + 1], far[i:i + 1], **kw)
        got = voxelize_mesh_raster(dm, cams[i:i + 1], near[i:i + 1].cuda(), far[i:i + 1].cuda(), **kw,
                                   dtype=torch.float64)
        assert got.device.type == "cuda" and torch.equal(got.cpu(), want)
        got = voxelize_mesh_raster(dm, cams[i:i + 1], near[i:i + 1].cuda(), far[i:i + 1].cuda(), **kw).cpu()
        assert _columns_differ(got, want) <= F32_MAX_FRACTION
        assert _far_bins(got, want, mesh, cams[i:i + 1], near[i:i + 1], far[i:i + 1], bins[i]) == 0


@cuda
def test_cuda_equals_interpreter(interpreted):
    """The same IEEE operations in the same order, and the lists sorted by (depth, triangle): the same bits."""
    from vsao_torch.kernels.meshvox_triton import voxelize_mesh_raster

    for key in _runs():
        mesh, cams, kw = _case(key)
        kw = {k: v.cuda() if isinstance(v, torch.Tensor) else v for k, v in kw.items()}
        for dt in ("float32", "float64"):
            got = voxelize_mesh_raster(mesh, cams, **kw, dtype=getattr(torch, dt), device="cuda")
            assert torch.equal(got.cpu(), interpreted[f"{key}/{dt}"]), (key, dt)


# --------------------------------------------------------------------------
# the subprocess side
# --------------------------------------------------------------------------

def _interpret_main(path_in, path_out):
    assert os.environ.get("TRITON_INTERPRET") == "1"
    import trimesh

    from vsao_torch.camera import camera_from_dict
    from vsao_torch.kernels import meshvox_triton as mt

    out = {"triton imported by the import": "triton" in sys.modules, "capacity": mt.CAPACITY}
    data = torch.load(path_in)
    cams = {k: camera_from_dict(v) for k, v in data["cameras"].items()}
    meshes = {k: mt.device_mesh(trimesh.Trimesh(v.numpy(), f.numpy(), process=False), "cpu")
              for k, (v, f) in data["meshes"].items()}
    for key, (mesh, names, kw) in data["runs"].items():
        for dt in ("float32", "float64"):
            out[f"{key}/{dt}"] = mt.voxelize_mesh_raster(meshes[mesh], [cams[n] for n in names], **kw,
                                                         dtype=getattr(torch, dt), device="cpu", **FEW_PROGRAMS)
    out["learned capacity/scene"] = meshes["scene"].capacity
    out["learned capacity/slabs"] = meshes["slabs"].capacity
    mesh, names, kw = data["runs"]["scene/solid"]
    fresh = mt.device_mesh(meshes[mesh].prepared, "cpu")
    out["capacity 2/scene/solid"] = mt.voxelize_mesh_raster(fresh, [cams[n] for n in names], **kw,
                                                            dtype=torch.float64, device="cpu", capacity=2,
                                                            **FEW_PROGRAMS)
    out["strided/scene/solid"] = mt.voxelize_mesh_raster(meshes[mesh], [cams[n] for n in names], **kw,
                                                         dtype=torch.float64, device="cpu", programs=3, block=64,
                                                         resolve_block=32)
    mesh, names, kw = data["runs"]["scene/open"]
    out["strided/scene/open"] = mt.voxelize_mesh_raster(meshes[mesh], [cams[n] for n in names], **kw,
                                                        dtype=torch.float32, device="cpu", programs=2, block=128,
                                                        resolve_block=64)
    mesh, names, kw = data["runs"]["scene/solid"]
    for b in range(2):
        one = {k: v[b:b + 1] if isinstance(v, torch.Tensor) else v for k, v in kw.items()}
        out[f"one{b}/scene/solid"] = mt.voxelize_mesh_raster(meshes[mesh], [cams[names[b]]], **one,
                                                             dtype=torch.float64, device="cpu", **FEW_PROGRAMS)
    torch.save(out, path_out)


def _ptx_main(path_out):
    import vsao_torch.kernels.meshvox_triton as mt

    setup, raster, resolve = mt._kernels()
    ops = {}
    for dt in ("fp32", "fp64"):
        jobs = {
            "setup": (setup, {"v_ptr": "*fp64", "f_ptr": "*i32", "par_ptr": "*fp64", "recg_ptr": f"*{dt}",
                              "recn_ptr": "*fp64", "reci_ptr": "*i32", "cnt_ptr": "*i64", "T": "i32", "H": "i32",
                              "W": "i32", "DT": "constexpr", "BLOCK": "constexpr"},
                      {"DT": getattr(mt.tl, "float32" if dt == "fp32" else "float64"), "BLOCK": mt.SETUP_BLOCK}),
            "raster": (raster, {"recg_ptr": f"*{dt}", "recn_ptr": "*fp64", "reci_ptr": "*i32", "cum_ptr": "*i64",
                                "cnt_ptr": "*i64", "xs_ptr": f"*{dt}", "ys_ptr": f"*{dt}", "xd_ptr": "*fp64",
                                "yd_ptr": "*fp64", "zbuf_ptr": "*fp64", "tbuf_ptr": "*i32", "count_ptr": "*i32",
                                "N": "i32", "T": "i32", "H": "i32", "W": "i32", "CAP": "i32", "SEARCH": "i32",
                                "NPROG": "i32", "BLOCK": "constexpr"}, {"BLOCK": mt.RASTER_BLOCK}),
        }
        if dt == "fp64":  # the resolve is float64 whatever the coverage dtype
            jobs["resolve"] = (resolve, {"zbuf_ptr": "*fp64", "tbuf_ptr": "*i32", "count_ptr": "*i32",
                                         "rpar_ptr": "*fp64", "scr_ptr": "*i64", "out_ptr": "*i32", "HW": "i32",
                                         "CAP": "i32", "LCAP": "i32", "NW": "i32", "thickness": "i64",
                                         "max_layers": "i32", "COINCIDENT": "constexpr", "SOLID": "constexpr",
                                         "BLOCK": "constexpr"},
                               {"COINCIDENT": 1, "SOLID": True, "BLOCK": mt.RESOLVE_BLOCK})
        for name, (kernel, sig, consts) in jobs.items():
            counts = ptx_op_counts(kernel, sig, consts, predicated=True)
            ops[f"{name}/{dt}"] = counts
    with open(path_out, "w") as f:
        json.dump(ops, f)


if __name__ == "__main__":
    script_main(_interpret_main, _ptx_main)
