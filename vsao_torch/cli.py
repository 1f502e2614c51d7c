"""The ``vsao`` command: ``vsao demo``, ``render``, ``bench``, ``bake`` and ``ao``."""
from __future__ import annotations

import argparse
import errno
import os
import sys
import time

from .arguments import (DefaultsHelpFormatter, add_compute_arguments, apply_compute_arguments, positive_float,
                        positive_int)
from .errors import ArgumentError, storage_error

__all__ = ["main"]


def _progress_bar(desc):
    from tqdm import tqdm

    bar = tqdm(total=0, desc=desc, unit="px", unit_scale=True, leave=False, file=sys.stderr)

    def update(done, total):  # redrawn at most every 0.1 s (tqdm's mininterval), however often it is called
        bar.total = total
        bar.update(done - bar.n)

    return bar, update


def _timed(fn, repeats=1, device="cpu"):
    """(output, median ms over ``repeats`` runs after one warm-up run, ``device`` synchronised)."""
    from .bench import measure

    out, ms, _ = measure(fn, device, repeats=repeats, budget_s=None)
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

    mesh, cam = demo_scene(args.width, args.height)
    print(f"vsao demo: built-in room-corner scene, {cam.width}x{cam.height}, radius {args.radius}, "
          f"reference {args.spp} spp, torch threads {torch.get_num_threads()}, device {args.device}", file=sys.stderr)
    gb, t_render = _timed(lambda: render_gbuffer(mesh, cam), repeats=3)
    x = Inputs(gb.depth, gb.normals, gb.K, mesh, [cam]).to(args.device)  # the reference stays on the CPU
    vsao, vsao_mesh, R = METHODS["vsao"], METHODS["vsao mesh"], args.radius
    runs = {"vsao poster": lambda: vsao(x, R, preset="poster")}
    for p in ("fast", "balanced", "accurate"):
        runs[f"vsao {p}"] = lambda p=p: vsao(x, R, preset=p)
    runs["vsao accurate, mesh"] = lambda: vsao_mesh(x, R, preset="accurate")
    for name in PEERS:  # the screen-space peers at their defaults
        runs[name] = lambda name=name: METHODS[name](x, R)
    results = {name: _timed(fn, repeats=3 if name == "vsao poster" else 1, device=args.device)
               for name, fn in runs.items()}
    results = {name: (ao.cpu(), ms) for name, (ao, ms) in results.items()}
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
    from .dataset.core import method_name
    from .io import AO_FORMATS, write_ao
    from .methods.registry import METHODS, Inputs
    from .scenes import as_mesh

    ext = os.path.splitext(args.out)[1].lower()
    if ext not in AO_FORMATS:
        raise ValueError(f"--out {args.out}: unsupported extension {ext or '(none)'}; expected one of "
                         f"{', '.join(AO_FORMATS)}")
    cam = load_camera(args.camera)
    mesh = as_mesh(args.mesh)
    settings = {"preset": args.preset} if args.method == "vsao" else {}
    name = method_name(args.method, args.preset, args.layers)
    method = METHODS[name]
    settings.update(_sample_counts(args, method.counts_taken(**settings)))
    x = Inputs(mesh=mesh, cameras=[cam])
    if "depth" in method.needs:
        from .render import render_gbuffer

        gb = render_gbuffer(mesh, cam)
        x = Inputs(gb.depth, gb.normals, gb.K, mesh, [cam])
    if name == "reference":  # Embree, on the CPU whatever --device
        bar, update = _progress_bar("reference")
        ao = method(x, args.radius, spp=args.spp, seed=args.seed, progress=update)
        bar.close()
    else:
        ao = method(x.to(args.device), args.radius, **settings).cpu()
    write_ao(args.out, ao)
    print(f"wrote {args.out} ({args.method}, {cam.width}x{cam.height})")
    return 0


def cmd_bench(args) -> int:
    from .bench import run

    return run(args)


def cmd_bake(args) -> int:
    from .dataset.bake import bake, spec_from_args
    from .dataset.inputs import parse_shard

    spec = spec_from_args(args)
    shard = parse_shard(args.shard)
    _check_summary(args.summary)
    if args.engine == "ray":
        from .dataset.ray_engine import bake_ray

        summary = bake_ray(args.inputs, args.out, spec, workers=args.workers, shard=shard,
                           webdataset=args.webdataset, progress=not args.quiet)
    else:
        summary = bake(args.inputs, args.out, spec, workers=args.workers, shard=shard, webdataset=args.webdataset,
                       progress=not args.quiet)
    return _finish_run(args, summary)


def cmd_ao(args) -> int:
    from .dataset.depthmaps import ao_depth_maps, spec_from_args
    from .dataset.inputs import parse_shard

    spec = spec_from_args(args)
    _check_summary(args.summary)
    summary = ao_depth_maps(args.depth, args.out, spec, shard=parse_shard(args.shard), pattern=args.pattern,
                            progress=not args.quiet)
    return _finish_run(args, summary)


def _check_summary(path) -> None:
    """Refuse a ``--summary`` that cannot be written before the run, not after its hours: a folder, or a
    path through a file (its temporary file would land beside the folder, outside anything asked)."""
    if not path:
        return
    if os.path.isdir(path):
        raise storage_error(IsADirectoryError(errno.EISDIR, os.strerror(errno.EISDIR), path), f"--summary {path}")
    up = os.path.dirname(os.path.abspath(path))
    while not os.path.exists(up):  # the nearest part of the path that exists must be a folder
        up = os.path.dirname(up)
    if not os.path.isdir(up):
        raise storage_error(NotADirectoryError(errno.ENOTDIR, os.strerror(errno.ENOTDIR), up), f"--summary {path}")


def _finish_run(args, summary: dict) -> int:
    """A dataset run's end: its summary to ``--summary`` if given; exit 1 if any item failed."""
    if args.summary:
        import json

        from .io import atomic_write_text

        try:
            atomic_write_text(args.summary, json.dumps(summary, indent=1) + "\n")
        except OSError as e:
            raise storage_error(e, f"--summary {args.summary}", "the run itself is finished and recorded in "
                                f"--out {args.out}; only the summary is not written") from None
    return 1 if summary["failed"] else 0


def build_parser() -> argparse.ArgumentParser:
    from .methods.presets import PRESETS
    from .methods.registry import PEERS

    p = argparse.ArgumentParser(prog="vsao", description="Voxel-space ambient occlusion (PyTorch).",
                                formatter_class=DefaultsHelpFormatter)
    version = sys.modules[__package__].__version__  # the package's, this file's (not the installed metadata's)
    p.add_argument("--version", action="version", version=f"vsao {version}")
    sub = p.add_subparsers(dest="command", required=True)
    d = sub.add_parser("demo", help="render the built-in scene, run VSAO and the Embree reference, "
                                    "write a figure and print a table", formatter_class=DefaultsHelpFormatter)
    d.add_argument("--out", default="vsao_demo", help="output folder")
    d.add_argument("--width", type=positive_int, default=320, help="image width, pixels")
    d.add_argument("--height", type=positive_int, default=240, help="image height, pixels")
    d.add_argument("--radius", type=positive_float, default=1.0,
                   help="AO radius R, scene units, set for the built-in scene, whose scale is known")
    d.add_argument("--spp", type=positive_int, default=256, help="reference rays per pixel")
    add_compute_arguments(d, device_note=" (VSAO and the peers; the reference is Embree, on the CPU)")
    d.set_defaults(func=cmd_demo)
    r = sub.add_parser("render", help="one view of a mesh to one AO file",
                       formatter_class=DefaultsHelpFormatter)
    r.add_argument("mesh", help="mesh or scene file (any format trimesh reads)")
    r.add_argument("--camera", required=True,
                   help="camera.json: width, height, fx, fy, cx, cy, znear, zfar, cam_to_world "
                        "(as vsao_torch.save_camera writes; docs/conventions.md)")
    r.add_argument("--method", choices=["vsao", "reference", *PEERS], default="vsao",
                   help="vsao, the Embree reference, or a screen-space peer")
    r.add_argument("--radius", type=positive_float, required=True,
                   help="AO radius R, scene units (all but the poster preset, whose box is fixed in bins)")
    r.add_argument("--spp", type=positive_int, default=256, help="reference rays per pixel")
    r.add_argument("--seed", type=int, default=0, help="the reference's random seed")
    r.add_argument("--preset", choices=list(PRESETS), default="balanced", help="VSAO preset")
    r.add_argument("--layers", choices=["mesh", "depth"], default="mesh",
                   help="VSAO over every surface layer of the mesh or only the rendered depth")
    r.add_argument("--directions", type=positive_int, default=None,
                   help="directions (hbao) or slices (gtao, vbao) per pixel; rays for vsao --layers depth "
                        "(default: the method's, or the preset's)")
    r.add_argument("--steps", type=positive_int, default=None,
                   help="samples per direction / slice side / ray (default: the method's, or the preset's)")
    r.add_argument("--samples", type=positive_int, default=None,
                   help="kernel points per pixel, ssao (default: the method's)")
    r.add_argument("--out", required=True, help="output .png (16-bit), .npy or .exr")
    add_compute_arguments(r, device_note=" (VSAO and the peers; the reference is Embree, on the CPU)")
    r.set_defaults(func=cmd_render)
    b = sub.add_parser("bench", help="the speed/accuracy trade of every method against ray tracing "
                                     "(tables, JSON and Pareto plots)", formatter_class=DefaultsHelpFormatter)
    from .bench import add_arguments

    add_arguments(b)
    b.set_defaults(func=cmd_bench)
    _add_bake_parser(sub, PRESETS)
    _add_ao_parser(sub)
    return p


_BAKE_HELPS = {
    "out": "output folder (manifest.jsonl, run.json, <mesh>/<view>_*.ext)",
    "radius": "AO radius: scene units (0.3) or a fraction of each mesh's bounding-box diagonal (0.05x)",
    "batch": "views of one mesh per AO batch",
    "method": "vsao, the Embree reference, or a screen-space peer",
    "threads": "; the AO process's (render workers take one; with --engine ray each AO actor uses its "
               "node's cores)"}
_AO_HELPS = {
    "out": "output folder (manifest.jsonl, run.json, <path>_ao.<fmt>)",
    "radius": "AO radius in the depth's units (metres for millimetre PNGs); no fraction form here",
    "batch": "maps of one size per AO batch",
    "method": "vsao over the depth map or a screen-space peer",
    "threads": ""}


def _dataset_parent(presets, methods, item: str, items: str, helps: dict, out_metavar=None) -> argparse.ArgumentParser:
    """The options ``vsao bake`` and ``vsao ao`` share, for a parser's ``parents``.

    Args:
        presets: the ``--preset`` choices; methods: the ``--method`` choices.
        item, items: what one item of the run is ("view"), what the inputs are ("meshes"), in the help texts.
        helps: the command's own help of ``out``, ``radius``, ``batch``, ``method`` and the note on ``threads``.
        out_metavar: ``--out``'s metavar (None: argparse's, OUT).
    """
    s = argparse.ArgumentParser(add_help=False)
    s.add_argument("--out", required=True, metavar=out_metavar, help=helps["out"])
    s.add_argument("--radius", required=True, help=helps["radius"])
    s.add_argument("--method", choices=methods, default="vsao", help=helps["method"])
    s.add_argument("--preset", choices=list(presets), default="balanced", help="VSAO preset")
    s.add_argument("--formats", default="npy", help="comma-separated of npy, png, exr")
    s.add_argument("--batch", type=positive_int, default=16, help=helps["batch"])
    s.add_argument("--shard", default="0/1", help=f"I/N: do {items} I, I+N, ... of the sorted inputs")
    add_compute_arguments(s, threads_note=helps["threads"])
    s.add_argument("--quiet", action="store_true", help="no progress bar")
    s.add_argument("--summary", default=None, help=f"also write the run's summary (counts, {item}s/s, time per "
                                                   f"stage) to this JSON file (default: none)")
    return s


def _add_bake_parser(sub, presets):
    from .dataset.bake import BAKE_METHODS
    from .dataset.views import VIEW_MODES

    k = sub.add_parser("bake", help="AO, depth, normals and cameras for N views of every mesh of a dataset "
                                    "(resumable; see docs/datasets.md)",
                       description="Bake the AO channel of a mesh dataset into --out, with a manifest.jsonl line "
                                   "per view. Run the same command again to resume.",
                       formatter_class=DefaultsHelpFormatter,
                       parents=[_dataset_parent(presets, BAKE_METHODS, "view", "meshes", _BAKE_HELPS)])
    k.add_argument("inputs", nargs="+", metavar="INPUT", help="mesh files, folders (searched recursively) or globs")
    k.add_argument("--views", type=positive_int, default=16, help="views per mesh")
    k.add_argument("--view-mode", choices=VIEW_MODES, default="sphere",
                   help="sphere: a seeded Fibonacci sphere; orbit: around --up at --elevation")
    k.add_argument("--cameras", default=None, help="camera.json, a JSON list or JSONL of cameras for every mesh "
                                                   "(default: --views placed by --view-mode)")
    k.add_argument("--width", type=positive_int, default=512, help="view width, pixels")
    k.add_argument("--height", type=positive_int, default=512, help="view height, pixels")
    k.add_argument("--fov", type=positive_float, default=50.0, help="vertical field of view, degrees")
    k.add_argument("--up", choices=["x", "y", "z"], default="y", help="the meshes' up axis (pybullet_data: z)")
    k.add_argument("--elevation", type=float, default=30.0, help="orbit elevation, degrees")
    k.add_argument("--layers", choices=["mesh", "depth"], default="mesh",
                   help="vsao over every surface layer of the mesh or the depth map only")
    k.add_argument("--spp", type=positive_int, default=64, help="reference rays per pixel")
    k.add_argument("--seed", type=int, default=0, help="view placement and reference seed")
    k.add_argument("--workers", type=int, default=None,
                   help="render processes (0: render in the AO process; default: 0 on 2 cores or fewer, else 1; "
                        "--engine ray: render tasks at once, default 1)")
    k.add_argument("--webdataset", action="store_true", help="also write WebDataset tar shards (DIR/webdataset)")
    k.add_argument("--engine", choices=["local", "ray"], default="local",
                   help="local processes or Ray Data (a local cluster, or RAY_ADDRESS)")
    k.set_defaults(func=cmd_bake)


def _add_ao_parser(sub):
    from .dataset.depthmaps import AO_METHODS, CONVENTIONS, NOT_DEPTH
    from .methods.presets import PRESETS

    a = sub.add_parser("ao", help="AO for depth maps that already exist (RGB-D datasets; resumable; see docs/datasets.md)",
                       description="AO of every depth map into --out, mirroring the input tree "
                                   "(<path>_ao.<fmt>), with a manifest.jsonl line per map. Run the same command "
                                   "again to resume.",
                       formatter_class=DefaultsHelpFormatter,
                       parents=[_dataset_parent(PRESETS, AO_METHODS, "map", "maps", _AO_HELPS, out_metavar="DIR")])
    a.add_argument("depth", nargs="+", metavar="DEPTH",
                   help="depth maps (.png 16-bit, .exr, .npy), folders (searched recursively) or globs; "
                        "0 (a hole) is background; a file named here is taken as given, of folders and globs "
                        "the files --pattern takes")
    a.add_argument("--pattern", default=None, metavar="GLOB",
                   help="of the .png/.exr/.npy files in a folder or glob, take those whose file name matches "
                        "GLOB (fnmatch, as '*_depth.*') (default: all but the AO and normals that bake and ao "
                        f"write: {' '.join(NOT_DEPTH)})")
    a.add_argument("--intrinsics", default=None, metavar="FILE",
                   help="camera.json, a JSON with fx, fy, cx, cy (optionally width, height), or a text 3x3 K "
                        "(or 4x4, as ScanNet's intrinsic_depth.txt) (default: --fx --fy --cx --cy)")
    for k in ("fx", "fy"):
        a.add_argument(f"--{k}", type=positive_float, default=None,
                       help="focal length, pixels (default: from --intrinsics)")
    for k in ("cx", "cy"):
        a.add_argument(f"--{k}", type=float, default=None,
                       help="principal point, pixels, see --convention (default: from --intrinsics)")
    a.add_argument("--convention", choices=CONVENTIONS, default=None,
                   help="of the intrinsics and --normals: opencv (pixel centres at integers, +Y down, +Z "
                        "forward; what TUM, ScanNet and Replica give; the default) or opengl (the "
                        "conventions'; the default for a camera.json)")
    a.add_argument("--depth-scale", type=positive_float, default=None, metavar="S",
                   help="stored value / S = depth (default 1000 for PNG: millimetres; 1 for EXR and npy; "
                        "TUM RGB-D PNGs: 5000)")
    a.add_argument("--normals", default=None, metavar="DIR",
                   help="folder of normals mirroring the depth tree (<path>.npy (H, W, 3) or 16-bit RGB "
                        "<path>.png) (default: estimated from the depth)")
    a.add_argument("--write-normals", action="store_true", help="also write the normals used (<path>_normals.*)")
    a.set_defaults(func=cmd_ao)


def _message(e: BaseException) -> str:
    """An error as the command says it: a library error naming an argument names its flag instead
    (every dataset argument's flag is its name with dashes: ``depth_scale`` -> ``--depth-scale``)."""
    if isinstance(e, ArgumentError):
        return e.naming("--" + e.argument.replace("_", "-"))
    return str(e)


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    try:
        apply_compute_arguments(args)  # every command computes: a bad --device stops it before any work
        return args.func(args)
    except (FileNotFoundError, ValueError, RuntimeError, ModuleNotFoundError) as e:
        print(f"vsao {args.command}: error: {_message(e)}", file=sys.stderr)
        return 2
    except OSError as e:  # a filesystem failure (full, read-only, a file where a folder should be): exit 1
        print(f"vsao {args.command}: error: {storage_error(e)}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
