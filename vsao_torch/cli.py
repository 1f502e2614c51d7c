"""The ``vsao`` command: ``vsao demo``, ``vsao render`` and ``vsao bench``."""
from __future__ import annotations

import argparse
import os
import sys
import time

__all__ = ["main"]


def _progress_bar(desc):
    from tqdm import tqdm

    bar = tqdm(total=0, desc=desc, unit="px", unit_scale=True, leave=False, file=sys.stderr)

    def update(done, total):  # redrawn at most every 0.1 s (tqdm's mininterval), however often it is called
        bar.total = total
        bar.update(done - bar.n)

    return bar, update


def _timed(fn, repeats=1):
    """(output, median ms over ``repeats`` runs after one warm-up run)."""
    from .bench import measure

    out, ms, _ = measure(fn, repeats=repeats, budget_s=None)
    return out, ms


def cmd_demo(args) -> int:
    import torch

    from . import metrics
    from .bench.report import demo_figure
    from .io import write_ao
    from .methods.registry import METHODS, PEERS, Inputs
    from .reference import reference_ao
    from .render import render_gbuffer
    from .scenes import demo_scene

    if args.threads:
        torch.set_num_threads(args.threads)
    mesh, cam = demo_scene(args.width, args.height)
    print(f"vsao demo: built-in room-corner scene, {cam.width}x{cam.height}, radius {args.radius}, "
          f"reference {args.spp} spp, torch threads {torch.get_num_threads()}", file=sys.stderr)
    gb, t_render = _timed(lambda: render_gbuffer(mesh, cam), repeats=3)
    x = Inputs(gb.depth, gb.normals, gb.K, mesh, [cam])
    vsao, vsao_mesh, R = METHODS["vsao"], METHODS["vsao mesh"], args.radius
    runs = {"vsao poster": lambda: vsao(x, R, preset="poster")}
    for p in ("fast", "balanced", "accurate"):
        runs[f"vsao {p}"] = lambda p=p: vsao(x, R, preset=p)
    runs["vsao accurate, mesh"] = lambda: vsao_mesh(x, R, preset="accurate")
    for name in PEERS:  # the screen-space peers at their defaults
        runs[name] = lambda name=name: METHODS[name](x, R)
    results = {name: _timed(fn, repeats=3 if name == "vsao poster" else 1) for name, fn in runs.items()}
    bar, update = _progress_bar("reference")
    t0 = time.perf_counter()
    ref = reference_ao(mesh, cam, args.radius, spp=args.spp, seed=0, progress=update)
    t_ref = (time.perf_counter() - t0) * 1e3
    bar.close()
    low_spp = max(1, args.spp // 16)
    low, t_low = _timed(lambda: reference_ao(mesh, cam, args.radius, spp=low_spp, seed=1), repeats=1)
    fg = gb.depth > 0
    rows = [(name, ms, metrics.score(ao, ref.ao, fg)) for name, (ao, ms) in results.items()]
    rows += [(f"reference {low_spp} spp", t_low, metrics.score(low.ao, ref.ao, fg)),
             (f"reference {args.spp} spp", t_ref, None)]
    ao = results["vsao accurate"][0]
    os.makedirs(args.out, exist_ok=True)
    fig_path = os.path.join(args.out, "demo.png")
    demo_figure(fig_path, gb.depth, gb.normals, results["vsao poster"][0], ao, ref.ao)
    write_ao(os.path.join(args.out, "vsao.png"), ao)
    write_ao(os.path.join(args.out, "reference.png"), ref.ao)
    print(f"G-buffer render (pyrender, {cam.width}x{cam.height}): {t_render:.1f} ms; "
          f"reference mean standard error {ref.mean_stderr:.4f}")
    print(f"{'method':<22} {'ms':>9} {'SSIM':>7} {'MAE':>7} {'contact MAE':>12}   (R = {args.radius})")
    for name, ms, s in rows:
        if s is None:
            print(f"{name:<22} {ms:>9.1f} {'(the reference scored against)':>28}")
        else:
            print(f"{name:<22} {ms:>9.1f} {s['ssim']:>7.4f} {s['mae']:>7.4f} {s['contact_mae']:>12.4f}")
    print(f"wrote {fig_path}, {os.path.join(args.out, 'vsao.png')}, {os.path.join(args.out, 'reference.png')}")
    return 0


def _sample_counts(args, allowed):
    """--directions/--steps/--samples given on the command line, checked against what the method takes."""
    given = {k: getattr(args, k) for k in ("directions", "steps", "samples") if getattr(args, k) is not None}
    extra = sorted(set(given) - set(allowed))
    if extra:
        what = f"--method {args.method}" + (f" --preset {args.preset}" if args.method == "vsao" else "")
        takes = ", ".join(f"--{a}" for a in allowed) or "none (with --layers mesh use the preset)"
        raise ValueError(f"{what} does not take --{extra[0]}; it takes {takes}")
    return given


def cmd_render(args) -> int:
    from .camera import load_camera
    from .io import AO_FORMATS, write_ao
    from .methods.registry import METHODS, Inputs
    from .scenes import as_mesh

    ext = os.path.splitext(args.out)[1].lower()
    if ext not in AO_FORMATS:
        raise ValueError(f"--out {args.out}: unsupported extension {ext or '(none)'}; expected one of "
                         f"{', '.join(AO_FORMATS)}")
    cam = load_camera(args.camera)
    mesh = as_mesh(args.mesh)
    settings = {}
    name = args.method
    if name == "vsao":
        name = "vsao" if args.preset == "poster" or args.layers == "depth" else "vsao mesh"
        settings["preset"] = args.preset
    method = METHODS[name]
    settings.update(_sample_counts(args, method.counts_taken(**settings)))
    x = Inputs(mesh=mesh, cameras=[cam])
    if "depth" in method.needs:
        from .render import render_gbuffer

        gb = render_gbuffer(mesh, cam)
        x = Inputs(gb.depth, gb.normals, gb.K, mesh, [cam])
    if name == "reference":
        bar, update = _progress_bar("reference")
        ao = method(x, args.radius, spp=args.spp, seed=args.seed, progress=update)
        bar.close()
    else:
        ao = method(x, args.radius, **settings)
    write_ao(args.out, ao)
    print(f"wrote {args.out} ({args.method}, {cam.width}x{cam.height})")
    return 0


def cmd_bench(args) -> int:
    from .bench import run

    return run(args)


def _positive_float(s):
    v = float(s)
    if not v > 0:
        raise argparse.ArgumentTypeError(f"must be > 0, got {s}")
    return v


def _positive_int(s):
    v = int(s)
    if v < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {s}")
    return v


def build_parser() -> argparse.ArgumentParser:
    from .methods.presets import PRESETS
    from .methods.registry import PEERS

    p = argparse.ArgumentParser(prog="vsao", description="Voxel-space ambient occlusion (PyTorch).")
    sub = p.add_subparsers(dest="command", required=True)
    d = sub.add_parser("demo", help="render the built-in scene, run VSAO and the Embree reference, "
                                    "write a figure and print a table")
    d.add_argument("--out", default="vsao_demo", help="output folder (default: ./vsao_demo)")
    d.add_argument("--width", type=_positive_int, default=320)
    d.add_argument("--height", type=_positive_int, default=240)
    d.add_argument("--radius", type=_positive_float, default=1.0, help="AO radius R, scene units (default 1)")
    d.add_argument("--spp", type=_positive_int, default=256, help="reference rays per pixel (default 256)")
    d.add_argument("--threads", type=_positive_int, default=None, help="torch threads (default: torch's)")
    d.set_defaults(func=cmd_demo)
    r = sub.add_parser("render", help="one view of a mesh to one AO file")
    r.add_argument("mesh", help="mesh or scene file (any format trimesh reads)")
    r.add_argument("--camera", required=True, help="camera.json (see CONVENTIONS)")
    r.add_argument("--method", choices=["vsao", "reference", *PEERS], default="vsao",
                   help="vsao (default), the Embree reference, or a screen-space peer")
    r.add_argument("--radius", type=_positive_float, default=1.0,
                   help="AO radius R, scene units (all but the poster preset, whose box is fixed in bins)")
    r.add_argument("--spp", type=_positive_int, default=256, help="reference rays per pixel")
    r.add_argument("--seed", type=int, default=0)
    r.add_argument("--preset", choices=list(PRESETS), default="balanced",
                   help="VSAO preset (default balanced; see README)")
    r.add_argument("--layers", choices=["mesh", "depth"], default="mesh",
                   help="voxelize every surface layer of the mesh (default) or only the rendered depth")
    r.add_argument("--directions", type=_positive_int, default=None,
                   help="directions (hbao) or slices (gtao, vbao) per pixel; rays for vsao --layers depth")
    r.add_argument("--steps", type=_positive_int, default=None, help="samples per direction / slice side / ray")
    r.add_argument("--samples", type=_positive_int, default=None, help="kernel points per pixel (ssao)")
    r.add_argument("--out", required=True, help="output .png (16-bit), .npy or .exr")
    r.set_defaults(func=cmd_render)
    b = sub.add_parser("bench", help="the speed/accuracy trade of every method against ray tracing "
                                     "(tables, JSON and Pareto plots)")
    from .bench import add_arguments

    add_arguments(b)
    b.set_defaults(func=cmd_bench)
    return p


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except (FileNotFoundError, ValueError, RuntimeError) as e:
        print(f"vsao {args.command}: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
