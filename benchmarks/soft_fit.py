r"""Fit the oriented estimator's free parameters to Embree references by
gradient descent, held out by scene: k folds of the scenes of
vsao_torch.scenes.scene_suite (stratified by kind,
vsao_torch.bench.scene_folds); each fold's fit sees every view of the other
folds' scenes only, and the HARD estimator with its parameters (what a
preset would run) is scored on every view of the fold's scenes. Reported:
the mean over folds and the worst fold, as benchmarks/accuracy_suite.py
reports its held-out columns (so its table compares).

    python benchmarks/soft_fit.py [--out benchmarks/results] [--iters 8] [--accurate-iters 3] [--threads 1]

The estimator a preset would run, depth-only voxels::

    ao = (1 - k (1 - VSAO(depth, normals; T = tau R))).clamp(0, 1) ** p

three free parameters, each kept positive by an exp: the thickness tau = T / R
filled behind every surface (today 0.5), the tone exponent p (today 1) and
the gain k on the occlusion (today 1). k is the second tone parameter, and
the last: p alone keeps 0 at 0 and sets the slope at 1 to p, so it cannot
lift the darkest pixels without brightening all; with k the curve keeps a
slope near 1 where most pixels are and lifts deep creases, which the
estimator over-darkens. Mesh-layer voxels (vs.mesh_voxel_ao) fill
interiors from the mesh, so only (p, k) are fitted there, on the hard output.

Loss: (1 - SSIM) + MAE, each the mean over views of this project's figure:
SSIM as :func:`vsao_torch.metrics.ssim` computes it (scikit-image's
uniform 7x7 window, sample covariance, background set to 1; written here
in torch and checked against it on every tuning view before fitting) and
MAE over foreground pixels. Both are the figures reported; MAE alone would
ignore structure and SSIM alone barely sees a uniform bias. (Fitting (p, k)
at a fixed tau by either alone or both moved held-out SSIM by < 0.0001 and
MAE by 0.0003.)

Descent: tau needs the march (soft forward and backward through every
tuning view: the cost of the fit), the tone only its output. So each
iteration marches once, fits (p, k) to that output with L-BFGS, and takes
one Adam step on log tau with the gradient of the loss at the fitted tone:
the gradient of the loss minimised over the tone (envelope theorem). Two
ways to get that gradient are compared: ``differentiable=True`` (soft
forward with its exact gradient; the tone is fitted to the soft output) and
``"straight_through"`` (the hard forward bit for bit, the soft gradient).
``accurate`` starts from balanced's straight-through fit. A grid of tau
(hard march, tone fitted at each) checks where the minimum lies.

References (1024 spp) are read from OUT/cache, shared with the accuracy
suite (computed there if missing). Writes soft_fit.json, soft_fit.md and
soft_fit.png (loss curves and the grid) to OUT. k fits over three quarters of
99 views each: hours on 2 cores (--scenes and --folds make it smaller).
--smoke: box_on_plane and room_corner (two folds) at 24x18, view 0, 16 spp, one
descent step, no accurate fit, two grid points.
"""
import dataclasses
import math
import os
import sys
import time

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn
from tqdm import tqdm

import vsao_torch as vs
from vsao_torch import kernels
from vsao_torch.bench import cached_reference, scene_folds
from vsao_torch.bench.harness import Benchmark, save_figure
from vsao_torch.methods.presets import get_preset
from vsao_torch.methods.soft import soft_oriented_ao, straight_through
from vsao_torch.scenes import scene_suite
from vsao_torch.voxel import fit_voxel_range, thickness_bins

#: scikit-image's SSIM: 7x7 uniform window, K1 = 0.01, K2 = 0.03, data range 1.
SSIM_WINDOW, SSIM_C1, SSIM_C2 = 7, 0.01 ** 2, 0.03 ** 2
#: scikit-image's default sample covariance over a window's 49 pixels.
SSIM_COV = SSIM_WINDOW ** 2 / (SSIM_WINDOW ** 2 - 1)
#: Adam step on log tau: 0.1 moves T by ~10 % a step, so 0.5 R -> 0.7 R takes
#: about 4; cosine-decayed to a tenth so the last steps settle.
LR = 0.1
#: tau / R of the grid check: around today's 0.5, as far as 3 R.
GRID = (0.25, 0.4, 0.55, 0.7, 0.85, 1.0, 1.5, 3.0)
#: Largest |torch SSIM - vs.ssim| allowed (both float64; measured ~1e-14).
SSIM_ORACLE_TOL = 1e-9


def ssim_torch(ao, ref, fg, ref_stats=None):
    """Differentiable :func:`vsao_torch.metrics.ssim`, per image.

    Args:
        ao, ref: (N, 1, H, W) float64; fg: (N, 1, H, W) bool foreground.
        ref_stats: ``ssim_stats(ref, fg)``, if already made (the fit scores
            many images against the same references).

    Returns:
        (N,) SSIM: background set to 1 in both, the mean over the pixels whose
        7x7 window lies inside the image (scikit-image crops the rest).
    """
    r, ur, vr = ssim_stats(ref, fg) if ref_stats is None else ref_stats
    a = torch.where(fg, ao, torch.ones_like(ao))
    ua = _window_mean(a)
    va, vx = SSIM_COV * (_window_mean(a * a) - ua * ua), SSIM_COV * (_window_mean(a * r) - ua * ur)
    s = (2 * ua * ur + SSIM_C1) * (2 * vx + SSIM_C2) / ((ua * ua + ur * ur + SSIM_C1) * (va + vr + SSIM_C2))
    return s.mean((1, 2, 3))


def ssim_stats(ref, fg):
    """(ref with background 1, its window means, its window variances)."""
    r = torch.where(fg, ref, torch.ones_like(ref))
    ur = _window_mean(r)
    return r, ur, SSIM_COV * (_window_mean(r * r) - ur * ur)


def _window_mean(x):
    """Mean over every 7x7 window inside the image."""
    return F.avg_pool2d(x, SSIM_WINDOW, 1)


def mae_torch(ao, ref, fg):
    """(N,) mean |ao - ref| over each image's foreground (:func:`vsao_torch.metrics.mae`)."""
    return ((ao - ref).abs() * fg).sum((1, 2, 3)) / fg.sum((1, 2, 3)).clamp(min=1)


def loss_fn(ao, views):
    """(1 - SSIM) + MAE, each the mean over views."""
    return (1 - ssim_torch(ao, views.ref, views.fg, views.ref_stats)).mean() + mae_torch(ao, views.ref, views.fg).mean()


def tone(ao, exponent, gain=1.0):
    """``(1 - gain (1 - ao)).clamp(0, 1) ** exponent``, exactly, with a finite
    gradient in ``exponent`` where the base is 0 (0 ** p = 0 has
    d/dp = 0 * log 0, NaN in autograd: the base is swapped for 1 there)."""
    b = (1 - gain * (1 - ao)).clamp(0, 1)
    pos = b > 0
    return torch.where(pos, torch.where(pos, b, torch.ones_like(b)) ** exponent, torch.zeros_like(b))


class Tone(nn.Module):
    """The tone curve's parameters, positive through exp: ``exponent`` p and
    (when ``gain``) the occlusion gain k; k = 1 when not fitted."""

    def __init__(self, exponent=1.0, gain=1.0, fit_gain=True):
        super().__init__()
        self.log_p = nn.Parameter(torch.tensor(math.log(exponent), dtype=torch.float64))
        self.log_k = nn.Parameter(torch.tensor(math.log(gain), dtype=torch.float64), requires_grad=fit_gain)

    def forward(self, ao):
        return tone(ao, self.log_p.exp(), self.log_k.exp())

    def values(self):
        return self.log_p.detach().exp().item(), self.log_k.detach().exp().item()


def fit_tone(tone_module, ao, views):
    """Fit the tone to fixed AO images by L-BFGS (2 parameters, a smooth
    loss: it converges in ~10 evaluations). Returns the loss reached."""
    params = [p for p in tone_module.parameters() if p.requires_grad]
    # A loss change below 1e-7 is below every figure's last digit.
    opt = torch.optim.LBFGS(params, lr=1, max_iter=20, tolerance_change=1e-7, line_search_fn="strong_wolfe")
    ao = ao.detach()

    def closure():
        opt.zero_grad()
        loss = loss_fn(tone_module(ao), views)
        loss.backward()
        return loss

    opt.step(closure)
    with torch.no_grad():
        return float(loss_fn(tone_module(ao), views))


class Views:
    """G-buffers, references and foreground of suite views, batched: ``ref``
    and ``fg`` are (N, 1, H, W); ``items`` keeps (scene, view, radius, mesh,
    cam, depth, normals, K) per view."""

    def __init__(self, items, refs):
        self.items = items
        self.ref = torch.cat(refs).double()
        self.fg = torch.cat([it[5] > 0 for it in items])
        self.ref_stats = ssim_stats(self.ref, self.fg)


def load(cache, width, height, spp, scenes=None, views=None):
    """scene -> (items, references) of every view (or of ``views``) of every suite scene (or of ``scenes``)."""
    per = {}
    for name, mesh, cams, radius in scene_suite(width, height, names=scenes or None):
        gb = vs.render_gbuffer(mesh, cams)
        items, refs = per.setdefault(name, ([], []))
        for v, cam in enumerate(cams):
            if views is not None and v not in views:
                continue
            ref, _ = cached_reference(cache, name, v, mesh, cam, radius, spp)
            items.append((name, v, radius, mesh, cam, gb.depth[v:v + 1], gb.normals[v:v + 1], gb.K[v:v + 1]))
            refs.append(ref)
    return per


def views_of(per, names):
    """Views of every view of the scenes ``names``."""
    return Views([it for n in names for it in per[n][0]], [r for n in names for r in per[n][1]])


def hard_ao(views, preset, tau):
    """The hard estimator at thickness tau R, (N, 1, H, W) float64."""
    return torch.cat([vs.voxel_ao(d, n, K, radius=R, preset=preset, thickness=tau * R)
                      for _, _, R, _, _, d, n, K in views.items]).double()


def mesh_ao(views, preset, tau=None):
    """Hard AO of mesh-layer voxels, (N, 1, H, W) float64: vs.mesh_voxel_ao,
    or (tau given) the same with T = tau R behind open surfaces."""
    out = []
    for _, _, R, mesh, cam, d, n, K in views.items:
        if tau is None:
            out.append(vs.mesh_voxel_ao(mesh, [cam], d, n, K, R, preset))
            continue
        cfg = get_preset(preset)  # as mesh_voxel_ao voxelizes, with another thickness
        near, far, bins = fit_voxel_range(d, R, cfg.bins_per_radius)
        # kernels.voxelize_mesh: rasterized where a kernel serves, else Embree multi-hit (it decides)
        vox = kernels.voxelize_mesh(mesh, [cam], near, far, bins, solid=True,
                                    thickness_bins=thickness_bins(tau * R, near, far, bins))
        out.append(vs.voxel_ao(d, n, K, radius=R, preset=preset, voxels=vox, near=near, far=far))
    return torch.cat(out).double()


def march(views, preset, log_tau, mode):
    """AO of every view at tau = exp(log_tau), carrying its gradient:
    ``mode`` True (soft forward) or "straight_through" (hard forward)."""
    cfg = get_preset(preset)
    out = []
    for _, _, R, _, _, d, n, K in views.items:
        soft = soft_oriented_ao(d, n, K, radius=R, config=dataclasses.replace(cfg, thickness=log_tau.exp() * R)).double()
        if mode == "straight_through":
            soft = straight_through(vs.voxel_ao(d, n, K, radius=R, preset=preset,
                                                thickness=log_tau.detach().exp().item() * R).double(), soft)
        out.append(soft)
    return torch.cat(out)


def fit(views, preset, mode, iters, tau0=0.5, p0=1.0, k0=1.0, lr=LR, bar=None):
    """Gradient descent on log tau, the tone fitted at every iterate.
    Returns (tau, p, k, curve): curve[i] has the iterate's values, the loss
    of the fitted forward and that of the hard one (the same for straight-through)."""
    log_tau = nn.Parameter(torch.tensor(math.log(tau0), dtype=torch.float64))
    tone_m = Tone(p0, k0)
    opt = torch.optim.Adam([log_tau], lr=lr)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, max(iters, 1), eta_min=lr / 10)
    curve = []
    for it in range(iters + 1):  # the last iterate is scored, not stepped from
        t = time.perf_counter()
        ao = march(views, preset, log_tau, mode)
        fit_tone(tone_m, ao, views)
        p, k = tone_m.values()
        # At the fitted tone the tone's own gradient is ~0: only log tau steps.
        loss = loss_fn(tone(ao, p, k), views)
        with torch.no_grad():
            hard = loss.item() if mode == "straight_through" else loss_fn(
                tone(hard_ao(views, preset, log_tau.detach().exp().item()), p, k), views).item()
        row = dict(iteration=it, tau=log_tau.detach().exp().item(), exponent=p, gain=k, loss=loss.item(),
                   hard_loss=hard)
        if it < iters:
            opt.zero_grad()
            loss.backward()
            row["grad_log_tau"] = log_tau.grad.item()
            opt.step()
            sched.step()
        row["s"] = time.perf_counter() - t
        curve.append(row)
        if bar is not None:
            bar.update(1)
            bar.set_postfix(tau=f"{row['tau']:.3f}", p=f"{p:.3f}", k=f"{k:.3f}", loss=f"{row['hard_loss']:.5f}")
    last = curve[-1]
    return last["tau"], last["exponent"], last["gain"], curve


def scores(ao, views):
    """Per view vs.score (scikit-image SSIM, foreground MAE, contact MAE)."""
    return [dict(scene=it[0], view=it[1], **vs.score(ao[i:i + 1].float(), views.ref[i:i + 1].float(),
                                                       views.fg[i:i + 1])) for i, it in enumerate(views.items)]


def mean(rows, key):
    vals = [r[key] for r in rows if np.isfinite(r[key])]
    return float(np.mean(vals)) if vals else float("nan")


def fit_fold(tuning, held, a):
    """One fold: the fits on ``tuning``, the grid check, and every variant
    scored on ``tuning`` and ``held`` (the fold's held-out scenes).
    Returns (fits, grid, variants)."""

    # The loss's SSIM is the reported one: checked on every tuning view.
    today = hard_ao(tuning, "balanced", get_preset("balanced").thickness_per_radius)
    gap = max(abs(float(ssim_torch(today[i:i + 1], tuning.ref[i:i + 1], tuning.fg[i:i + 1])[0])
                  - vs.ssim(today[i:i + 1], tuning.ref[i:i + 1], tuning.fg[i:i + 1])) for i in range(len(tuning.items)))
    if not gap < SSIM_ORACLE_TOL:
        raise AssertionError(f"torch SSIM differs from vsao_torch.metrics.ssim by {gap:.3g}")

    plan = [("balanced", True, a.iters), ("balanced", "straight_through", a.iters)]
    if a.accurate_iters > 0:
        plan.append(("accurate", "straight_through", a.accurate_iters))
    bar = tqdm(total=sum(n + 1 for *_, n in plan), desc="descent", file=sys.stderr)
    fits = []
    for preset, mode, iters in plan:
        start = {}
        if preset == "accurate":  # warm start: balanced's straight-through fit
            b = next(f for f in fits if f["preset"] == "balanced" and f["mode"] == "straight_through")
            start = dict(tau0=b["tau"], p0=b["exponent"], k0=b["gain"], lr=LR / 2)
        t = time.perf_counter()
        tau, p, k, curve = fit(tuning, preset, mode, iters, bar=bar, **start)
        fits.append(dict(preset=preset, mode=str(mode), iters=iters, tau=tau, exponent=p, gain=k, curve=curve,
                         s=time.perf_counter() - t))
    bar.close()

    # The grid check: hard march at each tau, (p, k) fitted there.
    grid = []
    for tau in a.grid:
        ao = hard_ao(tuning, "balanced", tau)
        tm = Tone()
        grid.append(dict(tau=tau, loss=fit_tone(tm, ao, tuning), loss_raw=float(loss_fn(ao, tuning)),
                         exponent=tm.values()[0], gain=tm.values()[1]))

    # Held-out scoring, hard estimator. For each fit: as fitted, and the tone
    # ablations refitted on the tuning views at its tau (T only; T and p).
    variants = []

    def add(label, preset, mode, tau, p, k, ao_t, ao_h):
        variants.append(dict(label=label, preset=preset, mode=mode, tau=tau, exponent=p, gain=k,
                             tuning=scores(tone(ao_t, p, k), tuning), held_out=scores(tone(ao_h, p, k), held)))

    for preset in dict.fromkeys(f["preset"] for f in fits):
        tau0 = get_preset(preset).thickness_per_radius
        add(f"{preset}, today", preset, "depth", tau0, 1.0, 1.0, hard_ao(tuning, preset, tau0),
            hard_ao(held, preset, tau0))
        for f in (f for f in fits if f["preset"] == preset):
            ao_t, ao_h = hard_ao(tuning, preset, f["tau"]), hard_ao(held, preset, f["tau"])
            tag = "soft" if f["mode"] == "True" else "straight-through"
            add(f"{preset}, {tag}: T only", preset, "depth", f["tau"], 1.0, 1.0, ao_t, ao_h)
            tm = Tone(fit_gain=False)
            fit_tone(tm, ao_t, tuning)
            add(f"{preset}, {tag}: T, p", preset, "depth", f["tau"], tm.values()[0], 1.0, ao_t, ao_h)
            add(f"{preset}, {tag}: T, p, k (fitted)", preset, "depth", f["tau"], f["exponent"], f["gain"], ao_t, ao_h)
    # Mesh layers: (p, k) fitted on the hard output; and the preset's T replaced by the depth fit's.
    st = {f["preset"]: f for f in fits if f["mode"] == "straight_through"}
    for preset in st:
        ao_t, ao_h = mesh_ao(tuning, preset), mesh_ao(held, preset)
        add(f"{preset}, mesh layers, today", preset, "mesh", get_preset(preset).thickness_per_radius, 1.0, 1.0,
            ao_t, ao_h)
        for fit_gain, label in ((False, "p"), (True, "p, k")):
            tm = Tone(fit_gain=fit_gain)
            fit_tone(tm, ao_t, tuning)
            add(f"{preset}, mesh layers: {label}", preset, "mesh", get_preset(preset).thickness_per_radius,
                *tm.values(), ao_t, ao_h)
        tau = st[preset]["tau"]
        add(f"{preset}, mesh layers: depth fit's T only", preset, "mesh", tau, 1.0, 1.0, mesh_ao(tuning, preset, tau),
            mesh_ao(held, preset, tau))
    return fits, grid, variants


def merge_folds(variants):
    """One variant per label: its held-out rows of every fold (each view once:
    the folds partition the scenes), its per-fold fitted values, and the
    summary: tuning mean over folds; held out mean over folds and worst fold."""
    out = {}
    for v in variants:
        m = out.setdefault(v["label"], dict(label=v["label"], preset=v["preset"], mode=v["mode"], per_fold=[],
                                            held_out=[]))
        m["held_out"] += v["held_out"]
        m["per_fold"].append(dict(fold=v["fold"], tau=v["tau"], exponent=v["exponent"], gain=v["gain"],
                                  tuning={k: mean(v["tuning"], k) for k in ("ssim", "mae", "contact_mae")},
                                  held_out={k: mean(v["held_out"], k) for k in ("ssim", "mae", "contact_mae")}))
    for m in out.values():
        pf = m["per_fold"]
        m.update(tau=float(np.mean([f["tau"] for f in pf])), exponent=float(np.mean([f["exponent"] for f in pf])),
                 gain=float(np.mean([f["gain"] for f in pf])))
        m["summary"] = dict(
            tuning={k: float(np.mean([f["tuning"][k] for f in pf])) for k in ("ssim", "mae", "contact_mae")},
            held_out={k: float(np.mean([f["held_out"][k] for f in pf])) for k in ("ssim", "mae", "contact_mae")},
            worst={"ssim": min(f["held_out"]["ssim"] for f in pf), "mae": max(f["held_out"]["mae"] for f in pf),
                   "contact_mae": max(f["held_out"]["contact_mae"] for f in pf)})
    return list(out.values())


bench = Benchmark("soft_fit", __doc__, threads=1, devices=("cpu",))
ap = bench.parser
ap.add_argument("--iters", type=int, default=8, help="descent steps per balanced fit (default: %(default)s)")
ap.add_argument("--accurate-iters", type=int, default=3,
                help="descent steps of accurate (0: skip it; default: %(default)s)")
ap.add_argument("--width", type=int, default=240, help="image width (default: %(default)s)")
ap.add_argument("--height", type=int, default=180, help="image height (default: %(default)s)")
ap.add_argument("--spp", type=int, default=1024, help="reference rays per pixel (default: %(default)s)")
ap.add_argument("--folds", type=int, default=4, help="folds of the hold-out by scene (default: %(default)s)")
ap.add_argument("--scenes", nargs="*", default=None, help="suite scenes (default: all)")
# --threads defaults to 1: on 2 shared cores, 2 threads made a view's march swing from 0.2 s to 17 s as other
# work took a core; 1 thread held 0.25 s.
#: --smoke: two scenes (two folds), one view, tiny, one step, two grid points.
SMOKE = dict(iters=1, accurate_iters=0, width=24, height=18, spp=16, folds=2, scenes=["box_on_plane", "room_corner"],
             views=[0], grid=GRID[2:4])


def main(argv=None):
    a = bench.parse(argv)
    a.views, a.grid = None, GRID
    if a.smoke:
        vars(a).update(SMOKE)
    t_start = time.perf_counter()
    cache = os.path.join(a.out, "cache")
    os.makedirs(cache, exist_ok=True)
    per = load(cache, a.width, a.height, a.spp, a.scenes, a.views)
    names = list(per)
    folds = scene_folds(names, min(a.folds, len(names)))
    fits, grid, variants = [], [], []
    for i, test in enumerate(folds):
        tuning, held = views_of(per, [n for n in names if n not in test]), views_of(per, test)
        print(f"fold {i}: {len(tuning.items)} tuning views, {len(held.items)} held-out views ({', '.join(test)})",
              file=sys.stderr)
        f, g, v = fit_fold(tuning, held, a)
        fits += [dict(x, fold=i) for x in f]
        grid += [dict(x, fold=i) for x in g]
        variants += [dict(x, fold=i) for x in v]
    variants = merge_folds(variants)

    total_s = time.perf_counter() - t_start
    md = report(fits, grid, variants, a, total_s, folds)
    bench.write(dict(size=[a.width, a.height], spp=a.spp, folds=folds, loss="(1 - SSIM) + MAE, means over views",
                     fits=fits, grid=grid, variants=variants, total_s=total_s), "\n".join(md))
    figure(fits, grid, bench.path("soft_fit.png"), a.grid)


def report(fits, grid, variants, a, total_s, folds):
    md = [f"Held out by scene: {len(folds)} folds (stratified by kind); each fold fitted on every view of the other "
          f"folds' scenes and scored on every view of its own; {a.width}x{a.height}, "
          f"{a.spp}-spp Embree references; {total_s / 60:.1f} min in all. Loss (1 - SSIM) + MAE. "
          "Every score below is of the hard estimator, `ao = (1 - k (1 - VSAO(T = tau R))).clamp(0, 1) ** p`.", "",
          ""] + [f"- fold {i}: {', '.join(f)}" for i, f in enumerate(folds)] + ["", "Fits (tau = T / R):", "",
          "| fold | preset | gradient | steps | tau | p | k | hard loss start -> end | minutes |",
          "|---|---|---|---|---|---|---|---|---|"]
    for f in fits:
        c = f["curve"]
        md.append(f"| {f['fold']} | {f['preset']} | {'soft' if f['mode'] == 'True' else 'straight-through'} | {f['iters']} | "
                  f"{f['tau']:.3f} | {f['exponent']:.3f} | {f['gain']:.3f} | {c[0]['hard_loss']:.5f} -> "
                  f"{c[-1]['hard_loss']:.5f} | {f['s'] / 60:.1f} |")
    md += ["", "Mean SSIM and MAE (foreground) over views; tuning: mean over folds of the fit's own scenes; held "
               "out: mean over folds / worst fold (compare accuracy_suite.md). tau, p, k: mean over the folds' fits:", "",
           "| estimator | tau | p | k | SSIM tuning | SSIM held out | MAE tuning | MAE held out | contact MAE held out |",
           "|---|---|---|---|---|---|---|---|---|"]
    for v in variants:
        t, h, w = v["summary"]["tuning"], v["summary"]["held_out"], v["summary"]["worst"]
        md.append(f"| {v['label']} | {v['tau']:.3f} | {v['exponent']:.3f} | {v['gain']:.3f} | {t['ssim']:.4f} | "
                  f"{h['ssim']:.4f} / {w['ssim']:.4f} | {t['mae']:.4f} | {h['mae']:.4f} / {w['mae']:.4f} | "
                  f"{h['contact_mae']:.4f} |")
    md += [""] + verdicts(variants)
    shown = [v for v in variants if "today" in v["label"] or "(fitted)" in v["label"] or "p, k" in v["label"]]
    md += ["", "Per scene, held out (its fold's fit; mean over its views), SSIM / MAE:", "",
           "| scene | " + " | ".join(v["label"] for v in shown) + " |", "|---" * (len(shown) + 1) + "|"]
    for scene in dict.fromkeys(r["scene"] for r in shown[0]["held_out"]):
        cells = []
        for v in shown:
            rows = [r for r in v["held_out"] if r["scene"] == scene]
            cells.append(f"{mean(rows, 'ssim'):.3f} / {mean(rows, 'mae'):.3f}")
        md.append(f"| {scene} | " + " | ".join(cells) + " |")
    md += ["", "Descent (tone fitted at every iterate; loss of the forward fitted, and of the hard one):", "",
           "| fit (fold) | iteration | tau | p | k | loss | hard loss | d loss / d log tau | s |",
           "|---|---|---|---|---|---|---|---|---|"]
    for f in fits:
        for c in f["curve"]:
            grad = f"{c['grad_log_tau']:+.4f}" if "grad_log_tau" in c else "-"
            md.append(f"| {f['preset']}, {'soft' if f['mode'] == 'True' else 'straight-through'} ({f['fold']}) | {c['iteration']} | "
                      f"{c['tau']:.3f} | {c['exponent']:.3f} | {c['gain']:.3f} | {c['loss']:.5f} | "
                      f"{c['hard_loss']:.5f} | {grad} | {c['s']:.0f} |")
    md += ["", "Grid check, balanced, hard march, (p, k) fitted at each tau on each fold's tuning scenes:", "",
           "| fold | tau | loss, tone fitted | loss, no tone | p | k |", "|---|---|---|---|---|---|"]
    md += [f"| {g['fold']} | {g['tau']} | {g['loss']:.5f} | {g['loss_raw']:.5f} | {g['exponent']:.3f} | "
           f"{g['gain']:.3f} |" for g in grid]
    return md


def verdicts(variants):
    """One line per fitted estimator: does it beat today's on held-out SSIM and MAE both?"""
    out = []
    for v in variants:
        if "today" in v["label"]:
            base = v["summary"]["held_out"]
            continue
        h = v["summary"]["held_out"]
        if "(fitted)" in v["label"] or "p, k" in v["label"]:
            win = h["ssim"] > base["ssim"] and h["mae"] < base["mae"]
            out.append(f"- {v['label']}: held-out SSIM (mean over folds) {h['ssim'] - base['ssim']:+.4f}, MAE {h['mae'] - base['mae']:+.4f} "
                       f"against today: {'wins' if win else 'does not win'}.")
    return out


def figure(fits, grid, path, ticks=GRID):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax0, ax1) = plt.subplots(1, 2, figsize=(10, 3.8))
    for f in fits:
        c = f["curve"]
        label = f"{f['preset']}, {'soft' if f['mode'] == 'True' else 'straight-through'}, fold {f['fold']}"
        line, = ax0.plot([r["iteration"] for r in c], [r["hard_loss"] for r in c], "o-", label=label + " (hard)")
        if f["mode"] == "True":
            ax0.plot([r["iteration"] for r in c], [r["loss"] for r in c], "x--", color=line.get_color(),
                     label=label + " (soft forward)")
        if f["preset"] == "balanced":
            ax1.plot([r["tau"] for r in c], [r["hard_loss"] for r in c], "o-", color=line.get_color(), ms=3,
                     label=label + " iterates")
    ax0.set_xlabel("iteration")
    ax0.set_ylabel("(1 - SSIM) + MAE, tuning views")
    ax0.legend(fontsize=7)
    for fold in dict.fromkeys(g["fold"] for g in grid):
        pts = [g for g in grid if g["fold"] == fold]
        ax1.plot([g["tau"] for g in pts], [g["loss"] for g in pts], "k.-", label=f"grid: hard, tone fitted, fold {fold}")
        ax1.plot([g["tau"] for g in pts], [g["loss_raw"] for g in pts], "k:", label=f"grid: hard, no tone, fold {fold}")
    ax1.set_xscale("log")
    ax1.set_xticks(ticks, [f"{g:g}" for g in ticks], fontsize=7)
    ax1.minorticks_off()
    ax1.set_xlabel("tau = T / R (balanced)")
    ax1.legend(fontsize=7)
    fig.tight_layout()
    save_figure(fig, path, dpi=80)


if __name__ == "__main__":
    main()
