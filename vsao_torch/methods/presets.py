"""The named VSAO settings, each a typed, frozen config; every constant is
explained once, here.

``poster`` is the poster's unoriented box count (Penmatsa, Nichols, Wyman),
kept as the baseline. ``fast``, ``balanced`` and ``accurate`` are the
oriented, world-scaled estimator of :mod:`vsao_torch.methods.vsao`.
The names are used by scripts outside this package and stay; the settings
behind a name may move when the estimator does.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, fields

__all__ = ["PosterPreset", "OrientedPreset", "PRESETS", "ORIENTED", "TRAVERSALS", "get_preset"]


class _Mapping:
    """Read access by key as well as by attribute: ``PRESETS["fast"]["bins_per_radius"]``
    as written before the configs were typed."""

    def __getitem__(self, key):
        if key not in self.keys():
            raise KeyError(key)
        return getattr(self, key)

    def keys(self):
        return [f.name for f in fields(self)]

    def get(self, key, default=None):
        return getattr(self, key) if key in self.keys() else default


@dataclass(frozen=True)
class PosterPreset(_Mapping):
    """The poster's box count: A = 1 - set / sampled over a box around each pixel's voxel."""

    #: Bins per pixel: the poster stores four 32-bit words (an RGBA32UI
    #: texel), 128 bins between near and far.
    bins: int = 128
    #: (pixels, bins) of the box: 7 x 7 pixels x 33 bins = 1617 voxels, 1616
    #: sampled with the pixel's own left out, as the poster counts.
    window: tuple = (7, 33)
    #: What is filled behind each visible surface of a depth map, scene
    #: units: the poster voxelizes solidly (Eisemann and Decoret 2008), so
    #: everything behind is filled (inf).
    thickness: float = math.inf


#: The ray traversals of :class:`OrientedPreset`.
TRAVERSALS = ("steps", "dda", "pyramid")


@dataclass(frozen=True)
class OrientedPreset(_Mapping):
    """Oriented VSAO: ``directions`` cosine-distributed rays per pixel, each
    cut into ``steps`` up to R and tested against the voxels."""

    #: M rays per pixel; cosine-distributed, so each weighs 1/M. The 16
    #: per-pixel rotations merged by the blur make 16 M effective directions.
    directions: int
    #: S steps per ray up to R; a step covers the depths from halfway back to
    #: the previous point, so S only sets how finely the ray is followed
    #: across pixel columns.
    steps: int
    #: Bins are R / bins_per_radius deep: a ray must leave its own bin before
    #: it can see anything, so finer bins see nearer occluders.
    bins_per_radius: int
    #: Thickness filled behind each depth-only surface, as a fraction of R
    #: (0.5 kept from 0.25 / 0.5 / 1.0 on the suite's tuning views).
    thickness_per_radius: float = 0.5
    #: The edge-aware 5x5 blur that merges the 16 rotations (and removes the
    #: poster's banding).
    blur: bool = True
    #: How a ray is followed through the columns: "steps" (``steps`` points,
    #: each testing the depths from halfway back to the previous one in its
    #: column), "dda" (every column the ray crosses, with the exact depth
    #: interval it spans there; ``steps`` is then unused) or "pyramid" (the
    #: same through OR-reduced cells that widen with distance, cost ~ log R,
    #: conservative: :mod:`vsao_torch.methods.pyramid`; ``steps`` unused).
    traversal: str = "steps"
    #: Tone curve after the blur, A' = max(0, 1 - gain (1 - A)) ** exponent
    #: (:func:`~vsao_torch.methods.screen.tone`): 1 and 1 leave the estimate
    #: as it is; other values are fitted to ray tracing by gradient descent
    #: (``benchmarks/soft_fit.py``).
    occlusion_gain: float = 1.0
    exponent: float = 1.0

    def __post_init__(self):
        if self.traversal not in TRAVERSALS:
            raise ValueError(f"`traversal` must be one of {list(TRAVERSALS)}, got {self.traversal!r}")
        for name in ("occlusion_gain", "exponent", "thickness_per_radius"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not 0 < v < math.inf:
                raise ValueError(f"`{name}` must be a positive finite number, got {v!r}")


#: The oriented settings sit on the Pareto front of SSIM against time over
#: the suite's tuning views, depth only and with mesh layers alike
#: (``benchmarks/tune_presets.py``, benchmarks/results/tune/tune.md; view 2
#: of every scene never seen). Steps buy more than directions there: the
#: blur already merges 16 rotations of the rays, while steps decide which
#: thin occluders a ray sees, so `balanced` went from 12 x 10 to 8 x 16
#: (both modes: higher SSIM, lower MAE, less time).
PRESETS = {
    "poster": PosterPreset(),
    "fast": OrientedPreset(directions=6, steps=6, bins_per_radius=12),
    "balanced": OrientedPreset(directions=8, steps=16, bins_per_radius=48),
    "accurate": OrientedPreset(directions=24, steps=16, bins_per_radius=48),
    # balanced's rays with the thickness and the tone curve fitted by gradient
    # descent (straight-through) to 1024-spp Embree references on the tuning
    # views, depth-only input (benchmarks/soft_fit.py, benchmarks/results/
    # soft_fit.md). Held out: mean SSIM 0.9605 -> 0.9629, MAE 0.0132 -> 0.0126
    # over the 16 scenes, but thin parts lose (thin_chair 0.967 -> 0.953):
    # a thicker T closes gaps behind them. So it is its own name, and
    # balanced keeps 0.5 R.
    "fitted": OrientedPreset(directions=8, steps=16, bins_per_radius=48, thickness_per_radius=0.774,
                             exponent=1.406, occlusion_gain=0.721),
}

#: The oriented presets' names.
ORIENTED = tuple(k for k, v in PRESETS.items() if isinstance(v, OrientedPreset))


def get_preset(name, kind=None):
    """PRESETS[name], checked; ``kind`` restricts it to one config type."""
    if name not in PRESETS or (kind is not None and not isinstance(PRESETS[name], kind)):
        allowed = sorted(PRESETS) if kind is None else [k for k, v in PRESETS.items() if isinstance(v, kind)]
        raise ValueError(f"`preset` must be one of {allowed}, got {name!r}")
    return PRESETS[name]
