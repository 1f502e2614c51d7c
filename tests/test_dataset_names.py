"""Issue 21, the input/naming half: through the real `vsao bake` / `vsao ao` (in subprocesses; a case
whose counterpart runs in one goes through the command's main in this process), output
names never collide (same basenames from two folders), never leave `--out` (a glob through `..`, a
symlinked folder under `--out`), and a symlink loop in a `**` glob ends with each mesh done once."""
import json
import os
import subprocess
import sys
import tarfile
from types import SimpleNamespace

import numpy as np
import trimesh

from helpers import manifest_lines, run_vsao

TINY = ["--views", "2", "--width", "16", "--height", "12", "--radius", "0.1x", "--up", "z", "--workers", "0",
        "--quiet"]


def _box(path, extents):
    path.parent.mkdir(parents=True, exist_ok=True)
    trimesh.creation.box(extents).export(path)


def _here(capsys, *args):
    """``vsao ARGS...`` through the command's own ``main`` in this process (the current folder set by the
    test): stderr, after an exit 0. The same parser, dispatch and naming as the real command."""
    from vsao_torch.cli import main

    capsys.readouterr()
    code = main([str(a) for a in args])
    err = capsys.readouterr().err
    assert code == 0, err
    return SimpleNamespace(stderr=err)


def _files(rec):
    return [p for ps in rec["files"].values() for p in (ps if isinstance(ps, list) else [ps])]


def _inside(out, rec):
    root = os.path.realpath(out)
    return all(os.path.commonpath([os.path.realpath(os.path.join(out, p)), root]) == root for p in _files(rec))


def test_bake_same_basenames_from_two_folders_keep_both(tmp_path, capsys, monkeypatch):
    _box(tmp_path / "a" / "duck.obj", (1.0, 1.0, 1.0))
    _box(tmp_path / "b" / "duck.obj", (2.0, 0.5, 0.3))
    _box(tmp_path / "c" / "teddy.obj", (1.0, 2.0, 1.0))
    for form in (["a/duck.obj", "b/duck.obj", "c/teddy.obj"], ["a", "b", "c"]):
        out = tmp_path / ("out-" + form[0][0] + str(len(form[0])))
        if form[0] == "a":  # the folders: the command's main in this process (the files: a real process)
            monkeypatch.chdir(tmp_path)
            p = _here(capsys, "bake", *form, "--out", out, *TINY)
        else:
            p = run_vsao("bake", *form, "--out", out, *TINY, cwd=tmp_path)
        recs = {(r["mesh"], r["view"]): r for r in manifest_lines(out)}
        assert len(recs) == 6 and all(r["status"] == "ok" for r in recs.values())
        a, b = recs[("a/duck.obj", 0)]["files"]["ao"][0], recs[("b/duck.obj", 0)]["files"]["ao"][0]
        assert a != b, "both meshes named one output"
        assert recs[("c/teddy.obj", 0)]["files"]["ao"][0] == "teddy/0000_ao.npy"  # no collision: today's name
        assert {a, b} == {"a/duck/0000_ao.npy", "b/duck/0000_ao.npy"}
        da = np.load(out / recs[("a/duck.obj", 0)]["files"]["depth"][0])
        db = np.load(out / recs[("b/duck.obj", 0)]["files"]["depth"][0])
        assert not np.array_equal(da, db), "one mesh's output holds the other's"
        assert "a/duck.obj" in p.stderr and "b/duck.obj" in p.stderr  # the renames are told


def test_bake_glob_through_dotdot_stays_inside_out(tmp_path):
    _box(tmp_path / "good" / "box.obj", (1.0, 1.0, 1.0))
    (tmp_path / "in" / "x").mkdir(parents=True)
    out = tmp_path / "o"
    p = run_vsao("bake", "in/*/../../good/box.obj", "--out", "o", *TINY, "--webdataset", cwd=tmp_path)
    recs = manifest_lines(out)
    assert len(recs) == 2 and all(r["status"] == "ok" and _inside(out, r) for r in recs)
    assert not (tmp_path / "good" / "box").exists(), "written beside the input, outside --out"
    for tar in (out / "webdataset").glob("*.tar"):
        with tarfile.open(tar) as t:
            assert not [n for n in t.getnames() if n.startswith("..") or n.startswith("/")]
    assert "good/box.obj" in p.stderr


def test_bake_refuses_a_symlinked_folder_under_out(tmp_path):
    _box(tmp_path / "in" / "box.obj", (1.0, 1.0, 1.0))
    _box(tmp_path / "in" / "cube.obj", (1.0, 0.5, 1.0))
    out, elsewhere = tmp_path / "o", tmp_path / "elsewhere"
    out.mkdir()
    elsewhere.mkdir()
    os.symlink(elsewhere, out / "box")  # out/box/0000_ao.npy would land in elsewhere/
    p = run_vsao("bake", "in", "--out", out, *TINY, cwd=tmp_path, check=False)
    assert p.returncode == 1
    assert os.listdir(elsewhere) == []
    recs = {(os.path.basename(r["mesh"]), r["view"]): r for r in manifest_lines(out)}
    assert all(recs[("cube.obj", v)]["status"] == "ok" for v in range(2))  # the other mesh goes on
    for v in range(2):
        err = recs[("box.obj", v)]["error"]
        assert recs[("box.obj", v)]["status"] == "failed" and "box.obj" in err and "outside --out" in err
        assert "\n" not in err


def _bake_with_timeout(args, cwd, timeout=150):
    # not run_vsao: today's code hangs here, and the test must fail in bounded time, not wait 300 s
    return subprocess.run([sys.executable, "-m", "vsao_torch", "bake", *map(str, args)], capture_output=True,
                          text=True, timeout=timeout, cwd=cwd)


def test_bake_symlink_loops_end_and_each_mesh_is_baked_once(tmp_path):
    _box(tmp_path / "in" / "loop" / "box.obj", (1.0, 1.0, 1.0))
    _box(tmp_path / "in" / "top.obj", (1.0, 0.5, 1.0))
    os.symlink(".", tmp_path / "in" / "loop" / "self")
    os.symlink("..", tmp_path / "in" / "loop" / "up")
    p = _bake_with_timeout(["in/loop/**/*.obj", "in/top.obj", "--out", "o", *TINY], tmp_path)
    assert p.returncode == 0, p.stderr[-2000:]
    meshes = sorted({r["mesh"] for r in manifest_lines(tmp_path / "o")})
    assert meshes == ["in/loop/box.obj", "in/top.obj"]  # each under its own path, once
    assert len(manifest_lines(tmp_path / "o")) == 4


def test_bake_one_mesh_reached_through_a_self_link_is_baked_once(tmp_path):
    _box(tmp_path / "in" / "box.obj", (1.0, 1.0, 1.0))
    os.symlink(".", tmp_path / "in" / "self")
    os.symlink("box.obj", tmp_path / "in" / "alias.obj")
    p = _bake_with_timeout(["in/**/*.obj", "--out", "o", *TINY], tmp_path)
    assert p.returncode == 0, p.stderr[-2000:]
    recs = manifest_lines(tmp_path / "o")
    assert sorted((r["mesh"], r["view"]) for r in recs) == [("in/box.obj", 0), ("in/box.obj", 1)]


# ---- vsao ao ------------------------------------------------------------------------------------

W, H = 16, 12


def _depth(path, tilt):
    path.parent.mkdir(parents=True, exist_ok=True)
    y, x = np.mgrid[0:H, 0:W].astype(np.float32)
    d = 1.5 + tilt * x / W
    d[4:8, 5:10] -= 0.2  # a box on the slope: some occlusion
    np.save(path, d.astype(np.float32))


def _intrinsics(tmp_path):
    p = tmp_path / "K.json"
    p.write_text(json.dumps({"fx": 14.0, "fy": 14.0, "cx": 7.5, "cy": 5.5, "width": W, "height": H}))
    return p


def _ao(tmp_path, *args, **kw):
    return run_vsao("ao", *args, "--intrinsics", _intrinsics(tmp_path), "--radius", "0.3", "--quiet",
                    cwd=tmp_path, **kw)


def _ao_here(tmp_path, capsys, monkeypatch, *args):
    """``_ao`` through the command's main in this process (the bake tests above run the real command)."""
    monkeypatch.chdir(tmp_path)
    return _here(capsys, "ao", *args, "--intrinsics", _intrinsics(tmp_path), "--radius", "0.3", "--quiet")


def test_ao_same_names_from_two_folders_keep_both(tmp_path, capsys, monkeypatch):
    _depth(tmp_path / "a" / "d.npy", 0.0)
    _depth(tmp_path / "b" / "d.npy", 0.8)
    _depth(tmp_path / "c" / "e.npy", 0.4)
    out = tmp_path / "o"
    p = _ao_here(tmp_path, capsys, monkeypatch, "a", "b", "c", "--out", out)
    recs = {r["depth"]: r for r in manifest_lines(out)}
    assert all(r["status"] == "ok" for r in recs.values()) and len(recs) == 3
    a, b = recs["a/d.npy"]["files"]["ao"][0], recs["b/d.npy"]["files"]["ao"][0]
    assert (a, b) == ("a/d_ao.npy", "b/d_ao.npy")
    assert recs["c/e.npy"]["files"]["ao"][0] == "e_ao.npy"  # no collision: today's name
    assert (out / a).read_bytes() != (out / b).read_bytes()
    assert "a/d.npy" in p.stderr


def test_ao_glob_through_dotdot_stays_inside_out(tmp_path):
    _depth(tmp_path / "good" / "d.npy", 0.3)
    (tmp_path / "in" / "x").mkdir(parents=True)
    out = tmp_path / "o"
    _ao(tmp_path, "in/*/../../good/d.npy", "--out", "o")
    recs = manifest_lines(out)
    assert len(recs) == 1 and recs[0]["status"] == "ok" and _inside(out, recs[0])
    assert not (tmp_path / "good" / "d_ao.npy").exists(), "written beside the input, outside --out"


def test_names_of_colliding_inputs_are_unique_and_deterministic(tmp_path, capsys):
    from vsao_torch.dataset.inputs import expand_inputs

    for rel in ("a/duck.obj", "b/duck.obj", "z/a/duck.obj", "c/cube.obj", "c/cube.stl"):
        (tmp_path / rel).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / rel).write_text("x")
    ext = {".obj", ".stl"}
    args = [tmp_path / "b/duck.obj", tmp_path / "z", tmp_path / "a/duck.obj", tmp_path / "c"]
    got = {os.path.relpath(p, tmp_path): n for p, n in expand_inputs(args, ext, "mesh")}
    # z's a/duck collides with nothing at first and keeps its name; a/duck.obj, renamed onto it, is a/duck~2
    assert got == {"a/duck.obj": "a/duck~2", "b/duck.obj": "b/duck", "z/a/duck.obj": "a/duck",
                   "c/cube.obj": "cube-obj", "c/cube.stl": "cube-stl"}
    assert expand_inputs(args[::-1], ext) == expand_inputs(args, ext)  # the order given changes nothing
    assert len(set(got.values())) == len(got)
    assert "a/duck.obj" in capsys.readouterr().err
