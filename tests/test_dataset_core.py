"""What `vsao bake` and `vsao ao` share, written once: the spec checks (errors
naming the argument, which the CLI names by its flag), the radius parsed
once, the registry name of what runs, the parent parser and the summary."""
import json

import numpy as np
import pytest

from vsao_torch.cli import _message, build_parser, main
from vsao_torch.dataset import BakeSpec
from vsao_torch.dataset.core import Radius, method_name
from vsao_torch.dataset.depthmaps import AoSpec, Intrinsics, ReadMap, Shaded, _shade
from vsao_torch.errors import ArgumentError
from vsao_torch.scenes import pybullet_data_path

DUCK = pybullet_data_path("duck.obj")
INTR = Intrinsics(40.0, 40.0, 16.0, 12.0)


@pytest.mark.parametrize("make,library,command", [
    (lambda: BakeSpec(radius="abc"), "radius 'abc': expected a distance", "--radius 'abc': expected a distance"),
    (lambda: BakeSpec(radius="0.1", formats=("jpg",)), "formats jpg: expected", "--formats jpg: expected"),
    (lambda: BakeSpec(radius="0.1", view_mode="spiral"), "view_mode 'spiral': expected one of sphere, orbit",
     "--view-mode 'spiral': expected one of sphere, orbit"),
    (lambda: BakeSpec(radius="0.1", views=0), "views: must be >= 1, got 0", "--views: must be >= 1, got 0"),
    (lambda: BakeSpec(radius="0.1", device="foo"), "`device` must be a torch device", "`--device` must be a torch"),
    (lambda: AoSpec(0.1, INTR, depth_scale=0.0), "depth_scale 0.0: must be > 0", "--depth-scale 0.0: must be > 0"),
    (lambda: AoSpec(0.1, INTR, convention="x"), "convention 'x': expected one of opencv, opengl",
     "--convention 'x': expected one of opencv, opengl"),
])
def test_library_errors_name_the_argument_and_the_cli_its_flag(make, library, command):
    with pytest.raises(ArgumentError) as e:
        make()
    assert str(e.value).startswith(library)
    assert _message(e.value).startswith(command)


def test_the_command_prints_the_flag(tmp_path, capsys):
    assert main(["bake", DUCK, "--out", str(tmp_path / "o"), "--radius", "0.1x0", "--quiet"]) == 2
    assert "vsao bake: error: --radius '0.1x0': expected a distance" in capsys.readouterr().err
    assert main(["ao", str(tmp_path), "--out", str(tmp_path / "o"), "--fx", "1", "--fy", "1", "--cx", "0",
                 "--cy", "0", "--radius", "1", "--normals", str(tmp_path / "nd")]) == 2
    assert f"vsao ao: error: --normals {tmp_path / 'nd'}: no such folder" in capsys.readouterr().err


def test_a_radius_is_parsed_once_and_recorded_as_given():
    spec = BakeSpec(radius=" 0.05X")
    assert spec.radius == Radius(0.05, True, " 0.05X") and spec.settings()["radius"] == " 0.05X"
    assert spec.radius.resolve([[0, 0, 0], [3, 4, 0]]) == pytest.approx(0.25)
    number = BakeSpec(radius=0.3)
    assert number.radius.value == 0.3 and not number.radius.relative and number.settings()["radius"] == 0.3
    assert BakeSpec(radius=spec.radius) == spec


def test_one_mapping_names_what_runs():
    assert method_name("vsao", "balanced", "mesh") == "vsao mesh"
    assert method_name("vsao", "poster", "mesh") == "vsao"  # poster has the depth map only
    assert method_name("vsao", "balanced", "depth") == "vsao"
    assert method_name("gtao", "balanced", "mesh") == "gtao"
    assert BakeSpec(radius="1").method_name == "vsao mesh"
    assert BakeSpec(radius="1", layers="depth").method_name == "vsao"
    assert AoSpec(1.0, INTR).method_name == "vsao"


def test_bake_and_ao_share_the_parent_options():
    sub = next(a for a in build_parser()._actions if a.dest == "command").choices
    shared = ("--out", "--radius", "--method", "--preset", "--formats", "--batch", "--shard", "--device", "--quiet",
              "--summary")
    bake, ao = ({o: a for a in sub[c]._actions for o in a.option_strings} for c in ("bake", "ao"))
    for flag in shared:
        b, a = bake[flag], ao[flag]
        assert (b.dest, b.default, b.type, b.required, b.nargs) == (a.dest, a.default, a.type, a.required, a.nargs)
    assert bake["--preset"].choices == ao["--preset"].choices
    assert bake["--formats"].help == ao["--formats"].help and bake["--device"].help == ao["--device"].help
    assert "views/s" in bake["--summary"].help and "maps/s" in ao["--summary"].help


def test_both_commands_write_their_summary_the_same_way(tmp_path):
    np.save(tmp_path / "d.npy", np.ones((24, 32), np.float32))
    runs = {"bake": ["bake", DUCK, "--radius", "0.1"],
            "ao": ["ao", str(tmp_path / "d.npy"), "--radius", "0.1", "--fx", "40", "--fy", "40", "--cx", "16",
                   "--cy", "12"]}
    for name, args in runs.items():  # shard 1/2 of one input: nothing to do, a summary all the same
        summary = tmp_path / f"{name}.json"
        assert main([*args, "--out", str(tmp_path / name), "--shard", "1/2", "--quiet", "--summary", str(summary)]) == 0
        s = json.loads(summary.read_text())
        assert (s["ok"], s["failed"], s["skipped"]) == (0, 0, 0) and set(s) >= {"seconds", "views_per_s", "stages_s"}


def test_shade_gives_each_map_its_ao_or_its_error():
    spec = AoSpec(0.5, INTR, method="ssao")
    depth = np.full((24, 32), 2.0, np.float32)
    maps = [ReadMap("a.npy", "a", depth, None, 0.0), ReadMap("b.npy", "b", depth * 1.5, None, 0.0)]
    shaded = _shade(spec, maps)
    assert [type(s) for s in shaded] == [Shaded, Shaded] and all(s.error is None for s in shaded)
    assert tuple(shaded[0].ao.shape) == (24, 32) and tuple(shaded[1].normals.shape) == (3, 24, 32)
