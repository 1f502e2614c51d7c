"""The cost study: time and peak memory of each family's default setting
against resolution, bins and radius, on the built-in scene."""
from __future__ import annotations

import os
import sys
from typing import NamedTuple

from .timing import Timing, machine_info, peak_memory
from .trade import EMBREE_SEED, SIZES, runner, write_json

__all__ = ["cost_methods", "run_cost"]


def cost_methods():
    """Each family's default setting: (family, label, params)."""
    return [("vsao", "fast", dict(preset="fast")), ("vsao", "balanced", dict(preset="balanced")),
            ("ssao", "16 samples", dict(samples=16)), ("hbao", "8x6", dict(directions=8, steps=6)),
            ("gtao", "4x8", dict(directions=4, steps=8)), ("vbao", "4x8", dict(directions=4, steps=8)),
            ("embree", "16 spp", dict(spp=16, seed=EMBREE_SEED))]


class CostPoint(NamedTuple):
    """One point of the cost study: which axis it varies and its value there,
    the image size and radius, the method family, its label and settings."""

    axis: str
    x: str
    size: tuple
    radius: float
    family: str
    label: str
    params: dict


def run_cost(out_dir, sizes=SIZES[:3], bins=(32, 64, 128, 256, 512), radii=(0.25, 0.5, 1.0, 2.0, 4.0),
             base_size=(320, 240), timing: Timing = Timing(), progress=True):
    """Time and peak memory against resolution (R = 1), bins (VSAO balanced)
    and radius (at ``base_size``), on the built-in scene; writes ``cost.json``."""
    from tqdm import tqdm

    from ..embree import EmbreeScene
    from ..render import render_gbuffer
    from ..scenes import demo_scene

    device = timing.device
    plan = [CostPoint("resolution", f"{w}x{h}", (w, h), 1.0, fam, label, p) for w, h in sizes
            for fam, label, p in cost_methods()]
    plan += [CostPoint("bins", str(b), base_size, 1.0, "vsao", "balanced", dict(preset="balanced", bins=b))
             for b in bins]
    plan += [CostPoint("radius", str(r), base_size, r, fam, label, p) for r in radii for fam, label, p in cost_methods()]
    rows, gbs = [], {}
    bar = tqdm(total=len(plan), desc="cost", unit="pt", file=sys.stderr, disable=not progress)
    for point in plan:
        w, h = point.size
        if point.size not in gbs:
            mesh, cam = demo_scene(w, h)
            gbs[point.size] = (render_gbuffer(mesh, cam), EmbreeScene(mesh), cam)
        gb, escene, cam = gbs[point.size]
        bar.set_postfix_str(f"{point.axis} {point.x} {point.family} {point.label}")
        fn = runner(point.family, point.params, gb, escene, cam, point.radius, device)
        _, ms, times = timing.measure(fn)
        mib = peak_memory(fn, device)
        rows.append(dict(axis=point.axis, x=point.x, family=point.family, setting=point.label, radius=point.radius,
                         size=f"{w}x{h}", fg_px=int((gb.depth > 0).sum()), ms=ms, times_ms=times, peak_mib=mib))
        bar.update(1)
    bar.close()
    meta = dict(machine=machine_info(device), device=str(device), scene="built-in (vsao demo)")
    write_json(os.path.join(out_dir, "cost.json"), dict(meta, rows=rows))
    return rows, meta
