"""The trade study: per scene of :func:`~vsao_torch.scenes.scene_suite`
(every view: 0, 1 and 2 by default) and per resolution, every setting of
every method family (VSAO presets, bins and mesh layers; SSAO, HBAO, GTAO,
VBAO sample counts; Embree at 1 ... 256 spp) -> time, SSIM (uniform and
Gaussian window), MAE, contact MAE and the share of gross errors against a
high-spp Embree reference on the same pixels; optionally at several
multiples of each scene's radius. Reports hold out whole scenes
(:mod:`.folds`), never views.

Each setting is timed on one view per scene (the first of ``views``; time
depends on the setting, not the view) and scored on every view, which keeps
a run short. VSAO and the peers are timed from the G-buffer (depth,
normals, K) to AO; the G-buffer's render time is reported apart. Embree's
time includes its primary rays (it needs no G-buffer). "vsao mesh" includes
voxelizing the mesh's layers with Embree.
"""
from __future__ import annotations

import json
import os
import sys
import time

import numpy as np
import torch

from ..io import atomic_path, atomic_write_text
from ..methods.registry import METHODS, Inputs
from .timing import Timing, machine_info

__all__ = ["TARGETS", "SIZES", "LIGHT_SCENES", "VIEWS", "DEFAULTS", "FAMILIES", "trade_settings", "default_settings",
           "runner", "cached_reference", "run_trade", "write_json"]

TARGETS = (0.90, 0.95, 0.97)
SIZES = ((320, 240), (640, 480), (1280, 720), (1920, 1080))
#: ``vsao bench --quick``: six scenes of different kinds (the default is the whole suite).
LIGHT_SCENES = ("room_corner", "city_block", "kiva_shelf", "samurai_monastery", "thin_chair", "duck_grazing")
#: Views scored per scene (all three: whole scenes are held out, not views).
VIEWS = (0, 1, 2)
#: Each family's default setting, as the trade labels it (the registry's
#: defaults; Embree at the spp whose SSIM matches ``vsao mesh balanced``).
DEFAULTS = {"vsao": "balanced", "vsao mesh": "balanced", "ssao": "16 samples", "hbao": "8x6", "gtao": "4x8",
            "vbao": "4x8", "embree": "64 spp"}
#: Method families as the tables name them (the registry's labels), in table order.
FAMILIES = tuple(m.label for m in METHODS.values())
_BY_LABEL = {m.label: m for m in METHODS.values()}
#: Seed of the Embree points of the trade (the references use 1000 + view).
EMBREE_SEED = 7


def trade_settings(full: bool = False):
    """(family, label, params) for every point of the trade study."""
    s = [("vsao", p, dict(preset=p)) for p in ("fast", "balanced", "accurate")]
    if full:  # the bins study: the cost tables' subject, not a choice a user makes here
        s += [("vsao", f"balanced, {b} bins", dict(preset="balanced", bins=b)) for b in (32, 64, 128, 256)]
    s += [("vsao mesh", p, dict(preset=p)) for p in ("fast", "balanced", "accurate")]
    s += [("ssao", f"{n} samples", dict(samples=n)) for n in ((4, 8, 16, 32, 64) if full else (4, 8, 16, 32))]
    grid = ((2, 4), (4, 8), (8, 12), (12, 16)) if full else ((2, 4), (4, 8), (8, 12))
    s += [(f, f"{d}x{k}", dict(directions=d, steps=k)) for f in ("gtao", "vbao") for d, k in grid]
    s += [("hbao", f"{d}x{k}", dict(directions=d, steps=k))
          for d, k in (((4, 4), (8, 6), (12, 8), (16, 12)) if full else ((4, 4), (8, 6), (12, 8)))]
    s += [("embree", f"{n} spp", dict(spp=n, seed=EMBREE_SEED)) for n in (1, 2, 4, 8, 16, 32, 64, 128, 256)]
    return s


def runner(family, params, gb, mesh, cam, radius, device):
    """A zero-argument callable computing AO (1, 1, H, W) for one setting, through the method registry."""
    method = _BY_LABEL[family]
    inputs = Inputs(gb.depth, gb.normals, gb.K, mesh, [cam]).to(device)
    method.check(**params)
    return lambda: method.run(inputs, radius, **params)


def cached_reference(cache, name, view, mesh, cam, radius, spp):
    """The high-spp reference of one suite view (seed 1000 + view), cached as
    .npy under ``cache`` (an interrupted run keeps what it finished).
    Returns (ao (1, 1, H, W), ms spent computing it, 0 when cached)."""
    from ..reference import reference_ao

    key = os.path.join(cache, f"{name}_v{view}_{cam.width}x{cam.height}_R{radius}_spp{spp}.npy")
    if os.path.exists(key):
        return torch.from_numpy(np.load(key)), 0.0
    t = time.perf_counter()
    ref = reference_ao(mesh, cam, radius, spp=spp, seed=1000 + view).ao
    ms = (time.perf_counter() - t) * 1e3
    with atomic_path(key) as tmp:
        np.save(tmp, ref.numpy())
    return ref, ms


def write_json(path, obj):
    atomic_write_text(path, json.dumps(obj, indent=1))


def default_settings():
    """(family, label, params): one setting per family, its default (:data:`DEFAULTS`): the smallest trade."""
    return [t for t in trade_settings() if DEFAULTS.get(t[0]) == t[1]]


def run_trade(out_dir, scenes=None, sizes=((320, 240),), full=False, ref_spp=1024, views=VIEWS,
              timing: Timing = Timing(), progress=True, radius_scales=(1.0,), families=None, settings=None):
    """Run the trade study (``scenes=None``: the whole suite) on ``views`` of
    each scene; writes ``trade.json`` after every scene and size. Each
    setting is timed on the first of ``views`` only (its other rows have
    ``ms`` None). ``radius_scales`` multiply each scene's radius (each scale
    is its own case, with its own references). ``families``: only these
    method families (default all). ``settings``: (family, label, params)
    points (default :func:`trade_settings` of ``full``). Returns (rows, meta)."""
    from tqdm import tqdm

    from ..embree import EmbreeScene
    from ..metrics import score
    from ..render import render_gbuffer
    from ..scenes import SCENE_KINDS, scene_suite

    views = list(dict.fromkeys(views))
    if not views or any(v not in VIEWS for v in views):
        raise ValueError(f"views must be among {list(VIEWS)}, got {views}")
    cache = os.path.join(out_dir, "cache")
    os.makedirs(cache, exist_ok=True)
    settings = [t for t in (trade_settings(full) if settings is None else settings)
                if families is None or t[0] in families]
    device = timing.device
    rows, meta = [], dict(machine=machine_info(device), ref_spp=ref_spp, views=views, timed_view=views[0],
                          device=str(device), repeats=timing.repeats, budget_s=timing.budget_s, full=full)
    bar = tqdm(desc="trade", unit="pt", file=sys.stderr, disable=not progress)
    for w, h in sizes:
        names = list(SCENE_KINDS) if scenes is None else list(scenes)
        bar.total = len(names) * len(sizes) * len(radius_scales) * len(settings) * len(views)
        unknown = [s for s in names if s not in SCENE_KINDS]
        if unknown:
            raise ValueError(f"unknown scene(s) {unknown}; the suite has {sorted(SCENE_KINDS)}")
        suite = {s[0]: s for s in scene_suite(w, h, names=None if scenes is None else names)}
        for name in names:
            _, mesh, cams, base_radius = suite[name]
            escene = EmbreeScene(mesh)
            for view in views:
                cam = cams[view]
                gb, render_ms, _ = timing._replace(device="cpu").measure(lambda: render_gbuffer(mesh, cam))
                fg = gb.depth > 0
                timed = view == views[0]
                for scale in radius_scales:
                    radius = base_radius * scale
                    case = f"{w}x{h}" + ("" if scale == 1 else f", R x{scale:g}")
                    ref, ref_ms = cached_reference(cache, name, view, escene, cam, radius, ref_spp)
                    for family, label, params in settings:
                        bar.set_postfix_str(f"{case} {name} v{view} {family} {label}")
                        fn = runner(family, params, gb, escene, cam, radius, device)
                        if timed:
                            ao, ms, times = timing.measure(fn)
                        else:  # time depends on the setting, not the view
                            ao, ms, times = fn(), None, []
                        rows.append(dict(scene=name, kind=SCENE_KINDS.get(name, "other"), view=view,
                                         size=f"{w}x{h}", case=case, family=family, setting=label, ms=ms,
                                         times_ms=times, radius=radius, fg_px=int(fg.sum()), render_ms=render_ms,
                                         **score(ao.cpu(), ref, fg)))
                        bar.update(1)
                    meta.setdefault("reference_ms", {})[f"{name} v{view} {case}"] = ref_ms
            write_json(os.path.join(out_dir, "trade.json"), dict(meta, rows=rows))
    bar.close()
    return rows, meta
