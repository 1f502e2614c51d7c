"""The ``vsao`` commands say what they are and what each flag means (issue 23):
``--version``; every flag's help with its default (or that it is required);
``--radius`` required where AO is computed on the user's data; ``--threads``
and ``--device`` on every command that computes, a bad device refused in one
line before any work; ``vsao ao`` over a real bake's folder taking its depth
maps only. In-process (``cli.main``): no subprocess start-up per case."""
import argparse
import os
import re

import pytest
import torch

import vsao_torch
from vsao_torch import save_camera
from vsao_torch.cli import build_parser, main
from vsao_torch.dataset.depthmaps import NOT_DEPTH, AoSpec, Intrinsics, depth_inputs
from vsao_torch.io import read_ao
from vsao_torch.scenes import pybullet_data_path

from helpers import manifest_lines

DUCK = pybullet_data_path("duck.obj")
#: Every command that computes AO, with the least it needs to parse (paths that need not exist:
#: a bad --device is refused before any of them is read).
COMMANDS = {"demo": ["demo", "--out", "{out}"],
            "render": ["render", "mesh.obj", "--camera", "camera.json", "--radius", "1", "--out", "{out}/ao.png"],
            "bench": ["bench", "--out", "{out}"],
            "bake": ["bake", "mesh.obj", "--out", "{out}", "--radius", "0.1"],
            "ao": ["ao", "depth", "--out", "{out}", "--fx", "40", "--fy", "40", "--cx", "16", "--cy", "12",
                   "--radius", "0.1"]}


def _commands():
    return next(a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction)).choices


def _entries(help_text: str) -> dict:
    """Of a rendered --help, each optional flag's entry (its lines joined, spaces collapsed), by flag."""
    entries, current = {}, None
    for line in help_text.splitlines():
        m = re.match(r"  (-\S+)", line)
        if m:
            current = m.group(1).rstrip(",")
            entries[current] = line
        elif current and line.startswith("   "):
            entries[current] += " " + line
        else:
            current = None
    return {k: " ".join(v.split()) for k, v in entries.items()}


def test_version(capsys):
    with pytest.raises(SystemExit) as e:
        main(["--version"])
    assert e.value.code == 0 and capsys.readouterr().out == f"vsao {vsao_torch.__version__}\n"


def test_every_flag_has_help_stating_its_default():
    """Every optional flag of every command: a help text, and the rendered --help states its
    default (the value itself where the parser has one) or that it is required."""
    commands = _commands()
    assert set(commands) == set(COMMANDS)
    for name, parser in commands.items():
        entries = _entries(parser.format_help())
        for action in parser._actions:
            if not action.option_strings or isinstance(action, (argparse._HelpAction, argparse._VersionAction)):
                continue
            flag = action.option_strings[0]
            where = f"vsao {name} {flag}"
            assert action.help and action.help.strip(), f"{where}: no help"
            text = entries[flag]
            if action.required:
                assert "(required)" in text, where
                continue
            assert "default" in text, f"{where}: its help does not state its default: {text}"
            value = action.default
            if action.nargs == 0:
                assert "(default: off)" in text, where
            elif isinstance(value, (list, tuple)):
                assert " ".join(map(str, value)) in text, where
            elif value is not None:
                assert str(value) in text, where
            assert text.count("(default:") <= 1, f"{where}: the default said twice: {text}"


@pytest.mark.parametrize("command", sorted(COMMANDS))
def test_every_computing_command_takes_threads_and_device(command, tmp_path, capsys):
    parser = _commands()[command]
    flags = {o: a for a in parser._actions for o in a.option_strings}
    assert flags["--threads"].default is None and flags["--device"].default == "cpu"
    assert "cores" in flags["--threads"].help and "cuda[:N]" in flags["--device"].help
    args = [a.format(out=tmp_path / "out") for a in COMMANDS[command]]
    bad = ["tpu", "cuda:x"] + ([] if torch.cuda.is_available() else ["cuda"])
    for device in bad:
        assert main([*args, "--device", device]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and "Traceback" not in err, err
        assert err.startswith(f"vsao {command}: error: --device {device}: expected cpu or cuda[:N]"), err
    assert not (tmp_path / "out").exists()  # refused before anything was made
    with pytest.raises(SystemExit) as e:
        main([*args, "--threads", "0"])
    assert e.value.code == 2 and "--threads" in capsys.readouterr().err


def test_render_requires_the_radius(tmp_path, capsys):
    with pytest.raises(SystemExit) as e:
        main(["render", DUCK, "--camera", str(tmp_path / "c.json"), "--out", str(tmp_path / "a.png")])
    assert e.value.code == 2 and "--radius" in capsys.readouterr().err


def test_render_on_the_device_and_threads_asked(tmp_path, bunny_on_floor):
    """--device cpu and --threads 1 reach the AO: the threads are set, the bytes are the default run's."""
    _, cam_at = bunny_on_floor
    save_camera(cam_at(24, 18), tmp_path / "c.json")
    base = ["render", pybullet_data_path("bunny.obj"), "--camera", str(tmp_path / "c.json"), "--radius", "0.5",
            "--preset", "fast"]
    threads = torch.get_num_threads()
    try:
        assert main([*base, "--out", str(tmp_path / "a.npy"), "--device", "cpu", "--threads", "1"]) == 0
        assert torch.get_num_threads() == 1
    finally:
        torch.set_num_threads(threads)  # the rest of the session keeps its threads
    assert main([*base, "--out", str(tmp_path / "b.npy")]) == 0
    a, b = read_ao(tmp_path / "a.npy"), read_ao(tmp_path / "b.npy")
    assert a.shape == (18, 24) and (a < 1).any() and (a == b).all()


def test_ao_over_a_bake_folder_takes_its_depth_maps_only(tmp_path):
    """A real bake (1 mesh, 2 views, 32x24, npy and png) holds AO, depth, normals and cameras;
    `vsao ao` over its folder lists and shades only the depth maps, every one ok."""
    bake = tmp_path / "bake"
    assert main(["bake", DUCK, "--out", str(bake), "--views", "2", "--width", "32", "--height", "24",
                 "--radius", "0.1x", "--preset", "fast", "--layers", "depth", "--formats", "npy,png",
                 "--workers", "0", "--quiet"]) == 0
    written = sorted(os.path.relpath(os.path.join(r, f), bake) for r, _, fs in os.walk(bake) for f in fs)
    assert {"duck/0000_ao.npy", "duck/0000_normals.png", "duck/0001_depth.png", "duck/0001_camera.json"} <= \
        set(written)
    depth = sorted(f for f in written if re.search(r"_depth\.(npy|png)$", f))
    assert len(depth) == 4
    out = tmp_path / "ao"
    assert main(["ao", str(bake), "--out", str(out), "--intrinsics", str(bake / "duck" / "0000_camera.json"),
                 "--radius", "0.01", "--preset", "fast", "--quiet"]) == 0
    records = manifest_lines(out)
    assert sorted(os.path.relpath(r["depth"], bake) for r in records) == depth
    assert all(r["status"] == "ok" for r in records)
    # the pattern picks among a folder's files; a file named on the command line is taken as given
    spec = AoSpec(0.01, Intrinsics(40.0, 40.0, 16.0, 12.0))
    got = depth_inputs([bake], str(out), spec, pattern="*_depth.npy")
    assert [os.path.relpath(p, bake) for p, _ in got] == ["duck/0000_depth.npy", "duck/0001_depth.npy"]
    got = depth_inputs([bake / "duck" / "0000_ao.npy"], str(out), spec)
    assert [os.path.relpath(p, bake) for p, _ in got] == ["duck/0000_ao.npy"]
    with pytest.raises(FileNotFoundError, match=re.escape(" ".join(NOT_DEPTH))):
        depth_inputs([str(bake / "duck" / "*_ao.*")], str(out), spec)


def test_default_pattern_names_what_a_bake_writes_besides_depth():
    """The default's exclusions are the channels bake writes with a depth suffix, and never depth."""
    import fnmatch

    from vsao_torch.dataset.bake import BakeSpec, view_files

    files = view_files("m", 0, BakeSpec(radius="1", formats=("npy", "png", "exr")))
    for channel, names in files.items():
        names = [names] if isinstance(names, str) else names
        for f in names:
            skipped = any(fnmatch.fnmatch(os.path.basename(f), x) for x in NOT_DEPTH)
            takes_depth_suffix = os.path.splitext(f)[1] in (".npy", ".png", ".exr")
            assert skipped == (channel != "depth" and takes_depth_suffix), (channel, f)
