"""Hold-out by scene: k-fold cross-validation over the suite's scenes.

A setting chosen (tuned, fitted, picked as a family's best) on some scenes
is scored on scenes it has never seen, every view of them: no view of a
held-out scene reaches the choice. A hold-out of views (view 2 of scenes
whose views 0 and 1 were tuned on) cannot see what does not carry from one
scene to another.

- :func:`scene_folds`: scenes -> k folds, stratified by kind
  (:data:`~vsao_torch.scenes.SCENE_KINDS`) so that every fold holds thin,
  cluttered and scanned scenes; within a kind a hash of the name (not its
  position in the list) decides, so appending scenes to the suite moves no
  scene of another kind and only some of its own kind.
- :func:`cross_validate`: for each fold, ``choose`` picks a setting from the
  other folds' rows only; the setting is scored on the fold's rows. Mean over
  folds and the worst fold.
"""
from __future__ import annotations

import hashlib
import math

import numpy as np

__all__ = ["scene_folds", "cross_validate", "fixed", "best_by", "CV_METRICS", "DEFAULT_FOLDS", "FOLD_SEED"]

#: Folds of the hold-out by scene: four, so each fold's test set is a quarter of
#: the suite (33 scenes: 8 or 9 held out) and each kind of at least four scenes
#: has one in every fold.
DEFAULT_FOLDS = 4
#: Seed of the fold assignment: fixed, so every report holds out the same
#: scenes; 3 is the first seed whose folds of the 33-scene suite differ in size
#: by at most one scene (8, 9, 8, 8).
FOLD_SEED = 3
#: What the cross-validation reports, and which way is worse (the worst fold).
CV_METRICS = {"ssim": min, "mae": max, "gross": max}


def _hash(text: str) -> int:
    return int.from_bytes(hashlib.sha256(text.encode()).digest()[:8], "big")


def scene_folds(names, k: int = DEFAULT_FOLDS, seed: int = FOLD_SEED, kinds=None) -> list[list[str]]:
    """``names`` split into ``k`` folds (lists of names, each in ``names``'
    order), stratified by kind.

    Within each kind the scenes are ranked by a hash of (seed, name) and dealt
    to the folds in turn, starting at a fold given by a hash of (seed, kind):
    each fold gets floor or ceil of (kind's count / k) scenes of every kind.
    Deterministic, independent of the order of ``names``; appending a scene
    leaves the folds of every scene of the other kinds as they were.

    Args:
        kinds: scene name -> kind (default :data:`vsao_torch.scenes.SCENE_KINDS`;
            a name it lacks is of kind "other").
    """
    if kinds is None:
        from ..scenes import SCENE_KINDS as kinds
    names = list(dict.fromkeys(names))
    if not 1 <= k <= len(names):
        raise ValueError(f"need 1 <= k <= {len(names)} (the scenes), got k = {k}")
    fold_of = {}
    by_kind = {}
    for n in names:
        by_kind.setdefault(kinds.get(n, "other"), []).append(n)
    for kind, members in by_kind.items():
        start = _hash(f"{seed}/kind/{kind}") % k
        for rank, n in enumerate(sorted(members, key=lambda n: (_hash(f"{seed}/{n}"), n))):
            fold_of[n] = (start + rank) % k
    return [[n for n in names if fold_of[n] == f] for f in range(k)]


def fixed(setting):
    """A ``choose`` that always picks ``setting`` (a fixed setting: a preset, a
    peer at one count): its cross-validation is its score per held-out fold."""
    return lambda train_rows: setting


def best_by(key, metric: str = "ssim", allowed=None):
    """A ``choose`` that picks, among the training rows' settings (``key(row)``,
    restricted to rows where ``allowed(row)``), the one of best mean ``metric``
    (highest SSIM; lowest otherwise)."""
    higher = metric == "ssim"

    def choose(train_rows):
        acc = {}
        for r in train_rows:
            if allowed is None or allowed(r):
                acc.setdefault(key(r), []).append(r[metric])
        if not acc:
            raise ValueError("no training row is allowed: nothing to choose from")
        means = {s: float(np.nanmean(v)) for s, v in acc.items()}
        return (max if higher else min)(means, key=lambda s: (means[s], str(s)))

    return choose


def _mean(rows, m):
    vals = [r[m] for r in rows if r.get(m) is not None and not (isinstance(r[m], float) and math.isnan(r[m]))]
    return float(np.mean(vals)) if vals else float("nan")


def cross_validate(rows, choose, folds, key=lambda r: (r["family"], r["setting"]), scene=lambda r: r["scene"],
                   metrics=tuple(CV_METRICS)) -> dict:
    """k-fold cross-validation by scene.

    For each fold: ``choose(train_rows)`` gets the rows of the other folds'
    scenes only and returns a setting; the fold's rows (every view of its
    scenes) whose ``key(row)`` equals it are scored: the mean of each metric.

    Args:
        rows: dicts, one per (scene, view, setting), with the ``metrics``.
        folds: lists of scene names (:func:`scene_folds`).

    Returns:
        ``{"folds": [{"fold", "scenes", "setting", "n", metric: mean, ...}],
        "mean": {metric: mean over folds}, "worst": {metric: worst fold}}``;
        "worst" is the lowest SSIM, the highest MAE and gross share.
    """
    out = []
    for i, test in enumerate(folds):
        test = set(test)
        train = [r for r in rows if scene(r) not in test]
        setting = choose(train)
        held = [r for r in rows if scene(r) in test and key(r) == setting]
        out.append(dict(fold=i, scenes=sorted(test), setting=setting, n=len(held),
                        **{m: _mean(held, m) for m in metrics}))
    scored = [f for f in out if f["n"]]
    worse = {m: CV_METRICS.get(m, min if m == "ssim" else max) for m in metrics}
    return dict(folds=out,
                mean={m: float(np.mean([f[m] for f in scored])) if scored else float("nan") for m in metrics},
                worst={m: float(worse[m](f[m] for f in scored)) if scored else float("nan") for m in metrics})
