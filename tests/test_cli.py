import json
import os
import subprocess
import sys

import numpy as np
import pytest

from vsao_torch import save_camera
from vsao_torch.io import read_ao, write_ao
from vsao_torch.scenes import pybullet_data_path


def _vsao(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "vsao_torch", *args], capture_output=True, text=True,
                          cwd=cwd, timeout=300)


def _in_process(capsys, *args):
    """``vsao ARGS...`` through the command's own ``main`` in this process: (exit code, stderr). The
    same parser, dispatch and error handling as the real command without its ~2 s of imports; every
    command behaviour about the process (its exit code, its stderr) also has a real subprocess here."""
    from vsao_torch.cli import main

    capsys.readouterr()
    try:
        code = main([str(a) for a in args])
    except SystemExit as e:  # argparse's usage errors
        code = e.code
    return code, capsys.readouterr().err


def test_demo_writes_figure_and_prints_table(tmp_path):
    r = _vsao("demo", "--out", str(tmp_path / "out"), "--width", "48", "--height", "36", "--spp", "16")
    assert r.returncode == 0, r.stderr
    for f in ("demo.png", "vsao.png", "reference.png"):
        assert (tmp_path / "out" / f).stat().st_size > 0
    assert "SSIM" in r.stdout and "vsao poster" in r.stdout and "vsao accurate" in r.stdout and "vbao" in r.stdout
    ao = read_ao(tmp_path / "out" / "vsao.png")
    assert ao.shape == (36, 48) and 0 <= ao.min() and ao.max() <= 1


def _check_render(tmp_path, out):
    ao = read_ao(out)
    assert ao.shape == (30, 40) and ao.dtype == np.float32
    assert (ao >= 0).all() and (ao <= 1).all() and (ao < 1).any()
    assert not [f for f in os.listdir(tmp_path) if f.startswith(".tmp-")]


@pytest.fixture
def bunny_camera(tmp_path, bunny_on_floor):
    _, cam_at = bunny_on_floor
    save_camera(cam_at(40, 30), tmp_path / "cam.json")
    return tmp_path / "cam.json"


def test_render_unseen_mesh_in_a_real_process(tmp_path, bunny_camera):
    """The real command renders a mesh it was never tuned on: exit 0, the map written whole."""
    out = tmp_path / "ao.exr"
    r = _vsao("render", pybullet_data_path("bunny.obj"), "--camera", str(bunny_camera), "--radius", "0.5",
              "--out", str(out))
    assert r.returncode == 0, r.stderr
    _check_render(tmp_path, out)


#: Every method and option set, each once, the three output formats in turn (each format at least
#: twice; the writers themselves are checked bit for bit in test_writers_are_atomic_and_follow_formats).
RENDER_CASES = [("vsao", []), ("vsao", ["--preset", "poster"]),
                ("vsao", ["--layers", "depth", "--preset", "fast", "--directions", "4"]),
                ("reference", []), ("ssao", ["--samples", "8"]), ("hbao", []),
                ("gtao", ["--directions", "2", "--steps", "4"]), ("vbao", [])]


@pytest.mark.parametrize("case", range(len(RENDER_CASES)))
def test_render_unseen_mesh_every_method(tmp_path, bunny_camera, capsys, case):
    method, extra = RENDER_CASES[case]
    out = tmp_path / f"ao{('.png', '.npy', '.exr')[case % 3]}"
    code, err = _in_process(capsys, "render", pybullet_data_path("bunny.obj"), "--camera", bunny_camera,
                            "--method", method, "--radius", "0.5", "--spp", "16", "--out", out, *extra)
    assert code == 0, err
    _check_render(tmp_path, out)


def test_render_errors_name_the_file(tmp_path, capsys):
    cam = tmp_path / "cam.json"
    cam.write_text(json.dumps({"width": 10}))
    r = _vsao("render", str(tmp_path / "missing.obj"), "--camera", str(cam), "--radius", "1",
              "--out", str(tmp_path / "a.png"))  # the real process: exit 2, the reason on stderr
    assert r.returncode == 2 and "camera file" in r.stderr and "missing key" in r.stderr and "fx" in r.stderr
    good = tmp_path / "good.json"
    from vsao_torch import Camera

    save_camera(Camera.from_fov(8, 6), good)
    code, err = _in_process(capsys, "render", tmp_path / "missing.obj", "--camera", good, "--radius", "1",
                            "--out", tmp_path / "a.png")
    assert code == 2 and "missing.obj" in err
    bad_mesh = tmp_path / "bad.obj"
    bad_mesh.write_text("this is not a mesh\n")
    code, err = _in_process(capsys, "render", bad_mesh, "--camera", good, "--radius", "1", "--out", tmp_path / "a.png")
    assert code == 2 and "bad.obj" in err
    code, err = _in_process(capsys, "render", bad_mesh, "--camera", good, "--radius", "1", "--out", tmp_path / "a.jpg")
    assert code == 2 and "a.jpg" in err
    assert not (tmp_path / "a.png").exists()


def test_render_rejects_counts_a_method_does_not_take(tmp_path, capsys):
    from vsao_torch import Camera

    save_camera(Camera.from_fov(8, 6), tmp_path / "c.json")
    code, err = _in_process(capsys, "render", pybullet_data_path("bunny.obj"), "--camera", tmp_path / "c.json",
                            "--method", "ssao", "--steps", "3", "--radius", "1", "--out", tmp_path / "a.png")
    assert code == 2 and "--method ssao does not take --steps" in err
    assert not (tmp_path / "a.png").exists()


def test_bench_runs_and_writes_tables(tmp_path, capsys):
    """The smallest trade (``vsao bench --smoke``: one scene at 32x24, view 0, a low-spp reference, each
    family's standard setting) through the real command: the files exist and every method family has a
    point scored against the reference. (tests/test_benchmarks.py runs benchmarks/trade.py --smoke for
    its files only; the rows are checked here.)"""
    out = tmp_path / "b"
    r = _vsao("bench", "--out", str(out), "--smoke")
    assert r.returncode == 0, r.stderr
    data = json.loads((out / "trade.json").read_text())
    fams = {row["family"] for row in data["rows"]}
    assert fams == {"vsao", "vsao mesh", "ssao", "hbao", "gtao", "vbao", "embree"}
    assert all(0 < row["ssim"] <= 1 and row["ms"] > 0 and row["view"] == 0 for row in data["rows"])
    assert "Xeon" in data["machine"] or "cores" in data["machine"]
    assert data["smoke"] is True and data["command"].startswith("vsao bench ") and "--smoke" in data["command"]
    assert not (out / "cost.json").exists()  # --smoke: no cost study
    assert (out / "trade_pareto.png").stat().st_size > 0 and "SSIM >= 0.95" in (out / "trade.md").read_text()
    (out / "trade.md").unlink()
    code, _ = _in_process(capsys, "bench", "--out", out, "--replot")
    assert code == 0 and "SSIM >= 0.95" in (out / "trade.md").read_text()
    code, err = _in_process(capsys, "bench", "--out", tmp_path / "empty", "--replot")
    assert code == 2 and "no trade.json" in err
    code, err = _in_process(capsys, "bench", "--out", out, "--scenes", "nowhere", "--sizes", "64x48", "--skip-cost")
    assert code == 2 and "nowhere" in err
    code, err = _in_process(capsys, "bench", "--sizes", "64by48")
    assert code == 2 and "64by48" in err


def test_bench_scores_every_setting_of_the_trade(tmp_path, capsys):
    """Every (family, setting) point of the default trade runs and is scored against the reference
    (the smallest image and reference: the command's own main, in this process; the process itself
    is checked in test_bench_runs_and_writes_tables)."""
    from vsao_torch.bench import trade_settings

    out = tmp_path / "b"
    code, err = _in_process(capsys, "bench", "--out", out, "--scenes", "box_on_plane", "--sizes", "24x18",
                            "--ref-spp", "4", "--repeats", "1", "--skip-cost", "--views", "0")
    assert code == 0, err
    rows = json.loads((out / "trade.json").read_text())["rows"]
    assert sorted((r["family"], r["setting"]) for r in rows) == sorted((f, label) for f, label, _ in trade_settings())
    assert all(0 < r["ssim"] <= 1 and r["ms"] > 0 and r["view"] == 0 and r["size"] == "24x18" for r in rows)


def test_bench_without_pybullet_names_the_extra(tmp_path):
    """A plain `pip install` has no pybullet (the suite's real meshes): one line naming the extra, exit 2."""
    code = ("import sys; sys.modules['pybullet_data'] = sys.modules['pybullet'] = None  # as if not installed\n"
            "from vsao_torch.cli import main; sys.exit(main(['bench', '--out', sys.argv[1]]))")
    p = subprocess.run([sys.executable, "-c", code, str(tmp_path / "b")], capture_output=True, text=True, timeout=120)
    assert p.returncode == 2 and "Traceback" not in p.stderr
    assert "pybullet" in p.stderr and "vsao_torch[bench]" in p.stderr


@pytest.mark.parametrize("patch,key", [({"fx": 0}, "fx"), ({"cam_to_world": [[0] * 4] * 4}, "cam_to_world"),
                                        ({"znear": 5, "zfar": 1}, "znear")])
def test_bad_camera_values_name_file_and_key(tmp_path, patch, key):
    from vsao_torch import Camera, load_camera

    d = Camera.from_fov(8, 6).to_dict() | patch
    p = tmp_path / "c.json"
    p.write_text(json.dumps(d))
    with pytest.raises(ValueError, match=rf"c\.json.*{key}"):
        load_camera(p)


def test_writers_are_atomic_and_follow_formats(tmp_path):
    ao = np.linspace(0, 1, 12, dtype=np.float32).reshape(3, 4)
    for ext in (".png", ".npy", ".exr"):
        write_ao(tmp_path / f"a{ext}", ao)
        tol = 0.5 / 65535 if ext == ".png" else 0
        assert np.abs(read_ao(tmp_path / f"a{ext}") - ao).max() <= tol
    from PIL import Image

    assert Image.open(tmp_path / "a.png").mode.startswith("I;16")
    umask = os.umask(0)
    os.umask(umask)
    assert (tmp_path / "a.png").stat().st_mode & 0o777 == 0o666 & ~umask  # not mkstemp's 0600
    (tmp_path / "keep.png").write_bytes(b"old")
    with pytest.raises(ValueError):
        write_ao(tmp_path / "keep.png", np.zeros((2, 2, 2)))
    assert (tmp_path / "keep.png").read_bytes() == b"old"
    assert not [f for f in os.listdir(tmp_path) if f.startswith(".tmp-")]


def test_cost_study_measures_time_and_memory(tmp_path):
    from vsao_torch.bench import cost_figure, cost_tables, run_cost
    from vsao_torch.bench.timing import Timing

    # each axis at its fewest points (two sizes, for the pixels' scaling; one bin count; one radius)
    rows, meta = run_cost(str(tmp_path), sizes=[(24, 18), (48, 36)], bins=(32,), radii=(0.5,),
                          base_size=(24, 18), timing=Timing(repeats=1), progress=False)
    assert {r["axis"] for r in rows} == {"resolution", "bins", "radius"}
    assert all(r["ms"] > 0 and r["peak_mib"] >= 0 for r in rows)
    big = [r for r in rows if r["axis"] == "resolution" and r["family"] == "vsao" and r["size"] == "48x36"]
    small = [r for r in rows if r["axis"] == "resolution" and r["family"] == "vsao" and r["size"] == "24x18"]
    assert big[0]["fg_px"] > 3 * small[0]["fg_px"]
    assert "Against bins" in cost_tables(rows, meta)
    cost_figure(rows, str(tmp_path / "cost.png"))
    assert (tmp_path / "cost.png").stat().st_size > 0 and (tmp_path / "cost.json").exists()
