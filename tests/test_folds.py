"""The hold-out by scene: folds partition the suite's scenes, stratified by
kind, decided by the names (not their order), stable when scenes are
appended; cross-validation never shows a held-out scene to the choice; and
`vsao bench` reports it."""
import json
import random

import numpy as np
import pytest
from helpers import run_vsao

from vsao_torch.bench import best_by, cross_validate, fixed, scene_folds
from vsao_torch.scenes import SCENE_KINDS


def test_folds_partition_the_suite_stratified_by_kind():
    names = list(SCENE_KINDS)
    folds = scene_folds(names, 4)
    assert len(folds) == 4 and sorted(sum(folds, [])) == sorted(names)
    sizes = [len(f) for f in folds]
    assert max(sizes) - min(sizes) <= 1, sizes
    for kind in set(SCENE_KINDS.values()):
        count = sum(k == kind for k in SCENE_KINDS.values())
        per_fold = [sum(SCENE_KINDS[n] == kind for n in f) for f in folds]
        assert max(per_fold) - min(per_fold) <= 1 and sum(per_fold) == count, (kind, per_fold)
    for f in folds:  # every fold tests thin, cluttered and scanned scenes
        assert {"thin", "clutter", "scanned"} <= {SCENE_KINDS[n] for n in f}


def test_folds_depend_on_the_names_not_their_order():
    names = list(SCENE_KINDS)
    shuffled = names[:]
    random.Random(1).shuffle(shuffled)
    assert [set(f) for f in scene_folds(shuffled, 4)] == [set(f) for f in scene_folds(names, 4)]
    assert scene_folds(names, 4) == scene_folds(names, 4)
    assert scene_folds(names, 4, seed=1) != scene_folds(names, 4, seed=2)
    with pytest.raises(ValueError, match="k"):
        scene_folds(names[:3], 4)


def test_folds_are_stable_when_scenes_are_appended():
    names = list(SCENE_KINDS)

    def fold_of(folds):
        return {n: i for i, f in enumerate(folds) for n in f}

    before = fold_of(scene_folds(names, 4))
    kinds = dict(SCENE_KINDS, new_cave="cave")  # a new kind: no scene moves
    after = fold_of(scene_folds(names + ["new_cave"], 4, kinds=kinds))
    assert all(after[n] == before[n] for n in names)
    kinds = dict(SCENE_KINDS, new_fence="thin")  # one more thin scene: only thin scenes may move
    after = fold_of(scene_folds(names + ["new_fence"], 4, kinds=kinds))
    assert all(after[n] == before[n] for n in names if SCENE_KINDS[n] != "thin")


def _rows():
    """Synthetic rows: 8 scenes x 3 views x 3 settings; setting "b" is best on
    every scene, by a margin that differs per scene."""
    g = np.random.default_rng(0)
    rows = []
    for s in range(8):
        for v in range(3):
            for k, setting in enumerate("abc"):
                rows.append(dict(scene=f"s{s}", view=v, family="f", setting=setting,
                                 ssim=0.8 + 0.05 * (k == 1) + 0.01 * s + 0.001 * g.random(),
                                 mae=0.05 - 0.01 * (k == 1), gross=0.001 * s))
    return rows


def test_cross_validation_never_shows_a_held_out_scene_to_the_choice():
    rows = _rows()
    kinds = {f"s{s}": "ab"[s % 2] for s in range(8)}
    folds = scene_folds([f"s{s}" for s in range(8)], 4, kinds=kinds)
    seen = []

    def choose(train):
        seen.append({r["scene"] for r in train})
        return best_by(lambda r: (r["family"], r["setting"]))(train)

    cv = cross_validate(rows, choose, folds)
    assert len(seen) == 4
    for fold, saw in zip(folds, seen):
        assert not saw & set(fold) and saw | set(fold) == set(kinds)
    for f, fold in zip(cv["folds"], folds):
        assert f["setting"] == ("f", "b") and f["n"] == 3 * len(fold)  # every view of the held-out scenes
        held = [r for r in rows if r["scene"] in fold and r["setting"] == "b"]
        assert f["ssim"] == pytest.approx(np.mean([r["ssim"] for r in held]))
    assert cv["mean"]["ssim"] == pytest.approx(np.mean([f["ssim"] for f in cv["folds"]]))
    assert cv["worst"]["ssim"] == min(f["ssim"] for f in cv["folds"])
    assert cv["worst"]["gross"] == max(f["gross"] for f in cv["folds"])
    # A fixed setting is scored as it is, chosen on nothing.
    cv_a = cross_validate(rows, fixed(("f", "a")), folds)
    assert all(f["setting"] == ("f", "a") for f in cv_a["folds"]) and cv_a["mean"]["ssim"] < cv["mean"]["ssim"]


def test_bench_reports_the_hold_out_by_scene(tmp_path):
    """Two scenes, every view, two families (the cheap ones), tiny images: the fold tables print
    (the real command), and --replot (its own main, in this process: the run is what is checked)
    writes them again."""
    out = tmp_path / "b"
    r = run_vsao("bench", "--out", out, "--scenes", "box_on_plane", "thin_chair", "--sizes", "32x24",
                 "--ref-spp", "8", "--repeats", "1", "--skip-cost", "--families", "hbao", "embree")
    for text in ("held out by scene", "fold 0: ", "fold 1: ", "Best setting of each family", "Per scene kind",
                 "timed on view 0 of each scene only", "| thin | 1 |"):
        assert text in r.stdout, text
    data = json.loads((out / "trade.json").read_text())
    assert data["views"] == [0, 1, 2] and data["folds"] == 4
    rows = data["rows"]
    assert {(x["scene"], x["view"]) for x in rows} == {(s, v) for s in ("box_on_plane", "thin_chair") for v in range(3)}
    assert all((x["ms"] is None) == (x["view"] != 0) for x in rows)  # timed on one view per scene
    assert all(0 <= x["gross"] <= 1 for x in rows)
    (out / "trade.md").unlink()
    from vsao_torch.cli import main

    assert main(["bench", "--out", str(out), "--replot"]) == 0
    assert "Best setting of each family" in (out / "trade.md").read_text()
