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
import warnings
from dataclasses import dataclass, fields, replace

import torch

from ..checks import MAX_SAMPLES, check_bins, check_count, check_thickness, check_window
from ..constants import EXTENT_CAP, SENSOR_BIAS

__all__ = ["PosterPreset", "OrientedPreset", "PRESETS", "RETIRED", "ORIENTED", "TRAVERSALS", "DEFAULT_PRESET", "get_preset",
           "configure"]

#: The preset every VSAO entry point uses when none is named (function,
#: Module, mesh layers, DataLoader transform, every command): the oriented
#: estimator at the Pareto knee of SSIM against time. ``poster`` is the
#: baseline, by name only (:func:`~vsao_torch.methods.poster.poster_ao`).
DEFAULT_PRESET = "balanced"

#: The soft march's logistic width s / R (``differentiable=``): on the demo
#: scene (balanced, 160 x 120, R = 1) mean |soft - hard| over the foreground
#: is 0.007 and 66 % of its pixels get a depth gradient above 1e-3 of the
#: largest; at 0.1 R: 0.059 and 91 %, at 0.005 R: 0.003 and 25 %.
DEFAULT_SOFTNESS = 0.02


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

    def __post_init__(self):
        check_bins(self.bins)
        check_window(self.window)
        check_thickness(self.thickness)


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
    #: Depth bins per pixel, a multiple of 32; None: enough for bins of
    #: R / bins_per_radius over the range (:func:`~vsao_torch.voxel.grid.bins_for_span`).
    bins: int | None = None
    #: Thickness filled behind each depth-only surface in scene units
    #: (``math.inf``: solid to the far end); None: ``thickness_per_radius`` R.
    #: The soft march also takes a one-element tensor here, to fit it.
    thickness: object = None
    #: The soft march's logistic width in units of R (``differentiable=``
    #: "soft" or "straight_through"; :mod:`vsao_torch.methods.soft`).
    softness: float = DEFAULT_SOFTNESS
    #: Sensor depth (RGB-D): where the depth measures noise of std sigma
    #: (:func:`~vsao_torch.methods.screen.depth_noise`), normals averaged over
    #: 7 x 7 pixels and ray origins this many sigmas nearer the camera, so that
    #: flat noisy surfaces do not occlude themselves
    #: (:func:`~vsao_torch.methods.screen.sensor_inputs`); 0: off. Rendered depth
    #: measures none: its AO is the same bit for bit.
    sensor_bias: float = SENSOR_BIAS
    #: Depth-only thickness per unit of the surface's screen extent, c in
    #: T = clamp(c e, THICKNESS_FLOOR R, cap) (:mod:`vsao_torch.voxel.thickness`;
    #: cap: ``thickness`` if given, else EXTENT_CAP R): a part as deep as it is
    #: wide on screen, a thin part thin. None: the constant slab
    #: thickness_at(R) behind every sample (0.1's model).
    thickness_per_extent: float | None = None

    def __post_init__(self):
        if self.traversal not in TRAVERSALS:
            raise ValueError(f"`traversal` must be one of {list(TRAVERSALS)}, got {self.traversal!r}")
        for name in ("occlusion_gain", "exponent", "thickness_per_radius"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not 0 < v < math.inf:
                raise ValueError(f"`{name}` must be a positive finite number, got {v!r}")
        check_count(self.directions, "directions", most=MAX_SAMPLES)
        check_count(self.steps, "steps", most=MAX_SAMPLES)
        if self.bins is not None:
            check_bins(self.bins)
        if self.thickness is not None and not torch.is_tensor(self.thickness):
            check_thickness(self.thickness)
        v = self.sensor_bias
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not 0 <= v < math.inf:
            raise ValueError(f"`sensor_bias` must be a finite number of noise sigmas >= 0 (0: off), got {v!r}")
        v = self.thickness_per_extent
        if v is not None and (isinstance(v, bool) or not isinstance(v, (int, float)) or not 0 < v < math.inf):
            raise ValueError(f"`thickness_per_extent` must be a positive finite number or None, got {v!r}")
        v = self.softness
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not 0 < v < math.inf:
            raise ValueError(f"`softness` must be a finite logistic width in units of R, > 0, got {v!r} "
                             "(differentiable='straight_through' keeps the hard forward)")

    def depth_cap(self, radius: float):
        """What the depth-only model fills behind a sample at most, scene units: the slab
        (``thickness_at``) without the extent model, else ``thickness`` or EXTENT_CAP R."""
        if self.thickness_per_extent is None or self.thickness is not None:
            return self.thickness_at(radius)
        return EXTENT_CAP * radius

    def thickness_at(self, radius: float):
        """The thickness in scene units at radius R: ``thickness``, or ``thickness_per_radius`` R."""
        return radius * self.thickness_per_radius if self.thickness is None else self.thickness


#: The oriented settings' rays (directions x steps, bins per R) sit on the Pareto front of SSIM
#: against time over the 16 scenes of the suite before issue 22 (``benchmarks/tune_presets.py``,
#: tuned then on views 0 and 1, a hold-out of views: rerun it, now by scene, before moving them).
#: Steps buy more than directions there: the blur already merges 16 rotations of the rays, while
#: steps decide which thin occluders a ray sees, so `balanced` went from 12 x 10 to 8 x 16.
PRESETS = {
    "poster": PosterPreset(),
    # Depth-only thickness: the extent model at c = 0.75 (cap EXTENT_CAP R), chosen in every fold
    # of the cross-validation over the suite's 33 scenes (benchmarks/thickness.py,
    # benchmarks/results/thickness.md): held-out SSIM 0.9605 -> 0.9692, MAE 0.0138 -> 0.0113, pixels
    # off by > 0.5 0.091 -> 0.060 %, thin parts over floors 0.949 -> 0.982 (balanced's rays).
    "fast": OrientedPreset(directions=6, steps=6, bins_per_radius=12, thickness_per_extent=0.75),
    "balanced": OrientedPreset(directions=8, steps=16, bins_per_radius=48, thickness_per_extent=0.75),
    "accurate": OrientedPreset(directions=24, steps=16, bins_per_radius=48, thickness_per_extent=0.75),
}
#: Names kept for the scripts that use them, each the preset it now means and why (a
#: DeprecationWarning says so once per call of :func:`get_preset`).
RETIRED = {
    # `fitted` (balanced's rays, a 0.774 R slab and a tone curve fitted to Embree on views of the
    # first 16 suite scenes) lost to `balanced` held out by scene (issue 22, `vsao bench`, 33 scenes,
    # 4 folds): SSIM 0.9580 against 0.9692, MAE 0.0152 against 0.0113; on the 17 scenes neither saw,
    # 0.9502 against 0.9698. So it goes, and its name means `balanced`.
    "fitted": ("balanced", "it lost to 'balanced' held out by scene (SSIM 0.958 against 0.969 on the 33-scene "
                           "suite, CHANGELOG 0.2.0)"),
}

PRESETS.update({name: PRESETS[target] for name, (target, _) in RETIRED.items()})

#: The oriented presets' names.
ORIENTED = tuple(k for k, v in PRESETS.items() if isinstance(v, OrientedPreset))


def get_preset(name, kind=None):
    """PRESETS[name], checked, or a config given as it is; ``kind``
    restricts it to one config type."""
    kinds = (PosterPreset, OrientedPreset) if kind is None else (kind,)
    if isinstance(name, kinds):
        return name
    if isinstance(name, str) and name in RETIRED:
        target, why = RETIRED[name]
        warnings.warn(f"preset {name!r} is retired and now means {target!r}: {why}", DeprecationWarning, stacklevel=3)
    if not isinstance(name, str) or name not in PRESETS or not isinstance(PRESETS[name], kinds):
        allowed = [k for k, v in PRESETS.items() if isinstance(v, kinds)]
        raise ValueError(f"`preset` must be one of {allowed} or a {' or '.join(k.__name__ for k in kinds)}, "
                         f"got {name!r}")
    return PRESETS[name]


def configure(preset, overrides: dict, kind=None):
    """The preset's config with ``overrides`` (its field names) replaced:
    ``configure("accurate", {"blur": False})``. A name that is not a field
    of that config is refused, naming the fields it has."""
    cfg = get_preset(preset, kind)
    unknown = sorted(set(overrides) - set(cfg.keys()))
    if unknown:
        label = preset if isinstance(preset, str) else type(cfg).__name__
        raise ValueError(f"preset {label!r} has no setting {', '.join(f'`{k}`' for k in unknown)}; "
                         f"it has {', '.join(f'`{k}`' for k in cfg.keys())}")
    return replace(cfg, **overrides) if overrides else cfg
