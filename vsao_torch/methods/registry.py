"""One registry of the AO methods: what each is called, what it needs, which
sample counts it takes (with defaults and ranges) and how to run it on a
view. The command line, the benchmarks and the tests all read it.

    >>> from vsao_torch.methods.registry import METHODS, Inputs
    >>> ao = METHODS["hbao"](Inputs(depth, normals, K), radius=1.0, directions=4)
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

import torch

from .gtao import gtao
from .hbao import hbao
from .poster import poster_ao
from .presets import DEFAULT_PRESET, ORIENTED, PRESETS, PosterPreset, get_preset
from .ssao import ssao
from .vbao import vbao
from .vsao import mesh_voxel_ao, voxel_ao

__all__ = ["Count", "Method", "Inputs", "METHODS", "PEERS"]


@dataclass(frozen=True)
class Count:
    """A sample count a method takes: its default (None: the preset's) and the range accepted."""

    name: str
    default: int | None
    low: int = 1
    high: int = 1 << 16
    help: str = ""


@dataclass
class Inputs:
    """What a method may read of one batch of views. depth (B, 1, H, W),
    normals (B, 3, H, W) or None, K (B, 3, 3); ``mesh`` (a path, trimesh or
    EmbreeScene) and ``cameras`` for the methods that need the scene."""

    depth: torch.Tensor | None = None
    normals: torch.Tensor | None = None
    K: torch.Tensor | None = None
    mesh: object = None
    cameras: list | None = None

    def to(self, device) -> "Inputs":
        move = (lambda t: None if t is None else t.to(device))
        return Inputs(move(self.depth), move(self.normals), move(self.K), self.mesh, self.cameras)


@dataclass(frozen=True)
class Method:
    """An AO method: ``method(inputs, radius, **settings)`` -> (B, 1, H, W) AO.

    ``label`` names its family in benchmark tables; ``needs`` lists the
    :class:`Inputs` fields it reads; ``counts`` the sample counts it takes;
    ``settings`` the other keywords it accepts (with their choices, or None).
    """

    name: str
    label: str
    summary: str
    needs: tuple
    run: Callable
    counts: tuple = ()
    settings: dict = field(default_factory=dict)
    takes: Callable | None = None  # settings -> names of the counts taken (default: all)

    def counts_taken(self, **settings) -> tuple:
        names = tuple(c.name for c in self.counts)
        return names if self.takes is None else self.takes(settings)

    def check(self, **kwargs) -> None:
        """Reject keywords the method does not take and counts out of range, naming them."""
        taken = set(self.counts_taken(**kwargs))
        for k, v in kwargs.items():
            if k in self.settings:
                choices = self.settings[k]
                if choices is not None and v not in choices:
                    raise ValueError(f"method {self.name!r}: `{k}` must be one of {list(choices)}, got {v!r}")
            elif k not in taken:
                takes = ", ".join(f"`{c}`" for c in sorted(taken | set(self.settings))) or "nothing"
                raise ValueError(f"method {self.name!r} does not take `{k}`; it takes {takes}")
            else:
                c = next(c for c in self.counts if c.name == k)
                if not isinstance(v, int) or isinstance(v, bool) or not c.low <= v <= c.high:
                    raise ValueError(f"method {self.name!r}: `{k}` must be an integer in [{c.low}, {c.high}], got {v!r}")

    def __call__(self, inputs: Inputs, radius: float, **kwargs) -> torch.Tensor:
        self.check(**kwargs)
        missing = [n for n in self.needs if getattr(inputs, n) is None]
        if missing:
            raise ValueError(f"method {self.name!r} needs {', '.join(missing)}")
        return self.run(inputs, radius, **kwargs)


def _vsao(x, radius, preset=DEFAULT_PRESET, **kw):
    if isinstance(get_preset(preset), PosterPreset):  # the box is fixed in pixels and bins: no radius
        return poster_ao(x.depth, preset=preset, **kw)
    return voxel_ao(x.depth, x.normals, x.K, radius=radius, preset=preset, **kw)


def _slice_counts(directions, steps, what):
    return (Count("directions", directions, help=f"{what} per pixel"),
            Count("steps", steps, help="samples per direction (per slice side)"))


#: Every AO method, name -> :class:`Method`: VSAO (depth only, and over the mesh's layers), the
#: screen-space peers and the ray-traced reference.
METHODS = {m.name: m for m in (
    Method("vsao", "vsao", "voxel-space AO from the depth buffer (any preset)", ("depth",), _vsao,
           counts=(Count("directions", None, help="rays per pixel (oriented presets)"),
                   Count("steps", None, help="steps per ray (oriented presets)")),
           settings=dict(preset=tuple(PRESETS), bins=None, blur=None, near=None, far=None, thickness=None,
                         window=None),
           takes=lambda s: () if s.get("preset", DEFAULT_PRESET) == "poster" else ("directions", "steps")),
    Method("vsao mesh", "vsao mesh", "voxel-space AO over every surface layer of the mesh",
           ("depth", "normals", "K", "mesh", "cameras"),
           lambda x, radius, preset=DEFAULT_PRESET: mesh_voxel_ao(x.mesh, x.cameras, x.depth, x.normals, x.K, radius,
                                                              preset),
           settings=dict(preset=ORIENTED)),
    Method("ssao", "ssao", "screen-space AO, hemisphere kernel (Mittring 2007)", ("depth", "K"),
           lambda x, radius, **kw: ssao(x.depth, x.normals, x.K, radius=radius, **kw),
           counts=(Count("samples", 16, help="kernel points per pixel"),), settings=dict(blur=None)),
    Method("hbao", "hbao", "horizon-based AO (Bavoil et al. 2008)", ("depth", "K"),
           lambda x, radius, **kw: hbao(x.depth, x.normals, x.K, radius=radius, **kw),
           counts=_slice_counts(8, 6, "directions"), settings=dict(blur=None)),
    Method("gtao", "gtao", "ground-truth AO (Jimenez et al. 2016)", ("depth", "K"),
           lambda x, radius, **kw: gtao(x.depth, x.normals, x.K, radius=radius, **kw),
           counts=_slice_counts(4, 8, "slices"), settings=dict(blur=None, falloff=None)),
    Method("vbao", "vbao", "visibility-bitmask AO (Therrien et al. 2023)", ("depth", "K"),
           lambda x, radius, **kw: vbao(x.depth, x.normals, x.K, radius=radius, **kw),
           counts=_slice_counts(4, 8, "slices"), settings=dict(blur=None, thickness=None)),
    Method("reference", "embree", "ray-traced reference (Embree, cosine-weighted rays)", ("mesh", "cameras"),
           lambda x, radius, spp=256, seed=0, progress=None: _reference(x, radius, spp, seed, progress),
           counts=(Count("spp", 256, help="rays per pixel"),), settings=dict(seed=None, progress=None)),
)}


def _reference(x, radius, spp, seed, progress):
    from ..reference import reference_ao  # Embree loads only when the reference is asked for

    return reference_ao(x.mesh, x.cameras, radius, spp=spp, seed=seed, progress=progress).ao


#: The screen-space peers of VSAO, name -> function.
PEERS = {"ssao": ssao, "hbao": hbao, "gtao": gtao, "vbao": vbao}
