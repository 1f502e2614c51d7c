"""``vsao bake``: the AO channel (with depth, normals and cameras) for every
view of every mesh of a dataset, into one folder with a manifest.

The work of one run, per mesh, in two stages any engine can place:

1. :func:`render_mesh` (worker processes): load the mesh, check it, place
   its cameras, render the G-buffers of the views still to do;
2. :func:`shade_and_write` (the process that owns the AO operator, and the
   GPU with ``device="cuda"``): AO for those views as one batch, files
   written atomically, one manifest record per view.

The local engine (:func:`bake`) runs stage 1 in a pool of processes started
once per run and stage 2 in the calling process as results arrive, so
rendering the next mesh overlaps the AO of this one. ``--engine ray``
(:mod:`vsao_torch.dataset.ray_engine`) places the same two functions in Ray
tasks and actors. Both write the same bytes.
"""
from __future__ import annotations

import concurrent.futures as cf
import dataclasses
import multiprocessing as mp
import os
import time
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from ..camera import camera_from_dict
from ..constants import MAX_VIEWS
from ..errors import ArgumentError, one_line
from .core import (FORMATS, Radius, channel_files, check_choice, check_count, check_device, check_formats, check_method,
                   method_name, output_path, parse_formats, record, registry_ao, write_images)
from .inputs import expand_inputs, select_shard
from .manifest import Manifest, RunLog, check_run_settings, device_kind, file_checksums, sweep_temporaries
from .views import VIEW_MODES, load_cameras, view_cameras

__all__ = ["BakeSpec", "MeshTask", "bake", "plan_bake", "shard_meshes", "spec_from_args", "chunk_tasks", "view_files",
           "start_bake", "write_bake_shards", "default_workers", "render_mesh", "shade_and_write", "mesh_extensions",
           "FORMATS", "BAKE_METHODS"]

#: Methods a bake can run: VSAO (any preset), the Embree reference and the screen-space peers.
BAKE_METHODS = ("vsao", "reference", "ssao", "hbao", "gtao", "vbao")
# trimesh's archive formats hold several files; a folder search skips them (name one to use it)
_ARCHIVES = {"bz2", "tar.bz2", "tar.gz", "zip", "stl_ascii"}


def mesh_extensions() -> set[str]:
    """Suffixes a folder search or a glob picks up: the mesh formats trimesh reads."""
    from ..scenes import trimesh

    return {"." + f for f in trimesh.available_formats() if f not in _ARCHIVES}


@dataclass(frozen=True)
class BakeSpec:
    """What a bake computes per view; every field but ``device`` and ``batch`` goes into ``run.json``.

    radius: a distance in scene units ("0.3" or 0.3) or a fraction of each
    mesh's bounding-box diagonal ("0.05x"), parsed into a
    :class:`~vsao_torch.dataset.core.Radius` (``run.json`` keeps it as
    given). method: one of :data:`BAKE_METHODS`;
    with ``vsao``, ``preset`` and ``layers`` ("mesh": every surface layer;
    "depth": the depth map only; ``poster`` always uses the depth map).
    formats: of "npy", "png", "exr", written for each channel that has the
    format (normals: npy and png). cameras: camera dicts for every mesh
    instead of placed views.
    """

    radius: Radius
    views: int = 16
    width: int = 512
    height: int = 512
    method: str = "vsao"
    preset: str = "balanced"
    layers: str = "mesh"
    spp: int = 64
    seed: int = 0
    formats: tuple = ("npy",)
    view_mode: str = "sphere"
    fov: float = 50.0
    up: tuple = (0.0, 1.0, 0.0)
    elevation: float = 30.0
    cameras: tuple | None = None
    device: str | None = None
    batch: int = 16

    def __post_init__(self):
        object.__setattr__(self, "radius", Radius.parse(self.radius))  # frozen: set once, here
        check_device(self.device)
        check_method(self.method, self.preset, BAKE_METHODS)
        check_choice("layers", self.layers, ("mesh", "depth"), "mesh or depth")
        check_formats(self.formats)
        check_choice("view_mode", self.view_mode, VIEW_MODES)
        for k in ("views", "width", "height", "spp", "batch"):
            check_count(k, getattr(self, k))
        if self.cameras is None:
            if self.views > MAX_VIEWS:  # refused before planning: 1e9 views ran out of memory after 46 s
                raise ArgumentError("views", "{arg} {views}: at most {most} views a mesh (a million Fibonacci "
                                    "directions are 0.2 degrees apart: more repeat each other)",
                                    views=self.views, most=MAX_VIEWS)
        _check_view_size("width" if self.cameras is None else "cameras", *self.view_size)

    @property
    def method_name(self) -> str:
        """The registry's name of what runs (``vsao mesh`` for VSAO over mesh layers)."""
        return method_name(self.method, self.preset, self.layers)

    def settings(self) -> dict:
        """What must match for a folder to be resumed: everything that changes the bytes written."""
        s = {k: v for k, v in dataclasses.asdict(self).items() if k not in ("device", "batch")}
        s["radius"] = self.radius.given
        if self.method != "reference":
            s.pop("spp")
        if self.method != "vsao":
            s.pop("preset"), s.pop("layers")
        if self.cameras is not None:
            for k in ("views", "view_mode", "fov", "up", "elevation", "width", "height"):
                s.pop(k)
        s["device"] = device_kind(self.device)
        return s

    @property
    def view_size(self) -> tuple[int, int]:
        """(width, height) of every view: the spec's, or the camera file's."""
        if self.cameras is None:
            return self.width, self.height
        return int(self.cameras[0]["width"]), int(self.cameras[0]["height"])

    @property
    def views_per_batch(self) -> int:
        """Views of one AO batch: ``batch``, fewer where their pixels would pass
        :data:`~vsao_torch.constants.MAX_PIXELS` (peak memory grows with a batch's pixels; a view's
        AO does not depend on its batch, so the bytes are the same)."""
        from ..checks import size_limit
        from ..constants import MAX_PIXELS, MAX_PIXELS_ENV

        w, h = self.view_size
        return max(1, min(self.batch, size_limit(MAX_PIXELS, MAX_PIXELS_ENV) // (w * h)))

    @property
    def view_ids(self) -> range:
        return range(len(self.cameras)) if self.cameras is not None else range(self.views)


def _check_view_size(argument, width, height) -> None:
    """The views' size, at most :data:`~vsao_torch.constants.MAX_PIXELS` (memory grows with it), refused naming
    ``argument`` (a bake's views share one size: no mesh could be done)."""
    from ..checks import check_pixels  # here: torch loads only once work starts

    try:
        check_pixels(int(height), int(width), "")
    except ValueError as e:  # its message starts with the (empty) place: the flag goes there
        raise ArgumentError(argument, "{arg}{rest}", rest=str(e)) from None


@dataclass
class MeshTask:
    """One mesh and the views of it a run still has to do."""

    path: str
    name: str
    views: list = field(default_factory=list)


def view_files(name: str, view: int, spec: BakeSpec) -> dict:
    """The paths (relative to the output folder) a view's record lists, by channel."""
    stem = f"{name}/{view:04d}"
    files = {c: channel_files(stem, c, spec.formats) for c in ("ao", "depth", "normals")}
    return {**files, "camera": f"{stem}_camera.json"}


def plan_bake(meshes, out, spec: BakeSpec) -> tuple[list[MeshTask], int]:
    """Of ``meshes`` ((path, name) pairs), the views not yet done in ``out``, and how many are done."""
    manifest = Manifest(out)
    records = manifest.records()
    tasks, skipped = [], 0
    for path, name in meshes:
        # a view with no record is to do: its file names are only made for the views to verify
        todo = [v for v in spec.view_ids if (r := records.get((path, v))) is None
                or not manifest.is_done(r, view_files(name, v, spec))]
        skipped += len(spec.view_ids) - len(todo)
        if todo:
            tasks.append(MeshTask(path, name, todo))
    return tasks, skipped


def shard_meshes(inputs, shard=(0, 1)) -> list[tuple[str, str]]:
    """(path, name) of the meshes of ``inputs`` that shard (I, N) does."""
    return select_shard(expand_inputs(inputs, mesh_extensions(), "mesh"), shard)


def _check_mesh(mesh, path) -> None:
    v = np.asarray(mesh.vertices)
    bad = ~np.isfinite(v).all(axis=1)
    if bad.any():
        raise ValueError(f"mesh file {path}: {int(bad.sum())} of {len(v)} vertices are NaN or infinite")
    from ..checks import check_coordinates, check_triangles

    check_coordinates(mesh.bounds, f"mesh file {path}")  # first: past it the loader scrambles the faces
    if not mesh.area > 0:
        raise ValueError(f"mesh file {path}: every triangle has zero area")
    check_triangles(len(mesh.faces), f"mesh file {path}")


def _recentred(mesh):
    """(the mesh moved so its bounds' centre is the origin, that centre, its world bounds).

    Rendering and voxelizing hold coordinates in float32: a sphere 1e7 from the origin baked mean AO
    0.29 against 1.00 at it (issue 21). Cameras move with the mesh (:func:`_shifted`), so depth, normals
    and AO (view space) are those of the world frame, and camera.json stays in the world frame. A mesh
    within :data:`~vsao_torch.constants.RECENTRE_BEYOND` of its sizes from the origin stays where it is
    (centre 0): its views stay bitwise what the library computes in the world frame, and folders baked
    before resume with the same bytes.
    """
    from ..constants import RECENTRE_BEYOND
    from ..scenes import trimesh

    bounds = np.asarray(mesh.bounds, np.float64)
    centre = bounds.mean(axis=0)
    if np.abs(centre).max() <= RECENTRE_BEYOND * np.linalg.norm(bounds[1] - bounds[0]):
        return mesh, np.zeros(3), bounds
    return trimesh.Trimesh(np.asarray(mesh.vertices, np.float64) - centre, mesh.faces, process=False), centre, bounds


def _shifted(cam, offset):
    """``cam`` with its position moved by ``offset`` (the same view of a mesh moved by it)."""
    m = cam.cam_to_world.copy()
    m[:3, 3] += offset
    return dataclasses.replace(cam, cam_to_world=m)


_LAST_MESH = {}  # a worker's last mesh, by path: the chunks of one mesh usually come to one worker in turn


def render_mesh(task: MeshTask, spec: BakeSpec) -> dict:
    """Stage 1 of a bake: the mesh and the G-buffers of ``task.views``.

    Returns a picklable dict: ``error`` (None, or one line naming the file and
    the reason; then nothing else), ``vertices`` (re-centred: ``centre`` added
    gives world coordinates), ``faces``, ``centre``, ``bounds`` (world),
    ``cameras`` (dicts, world frame), ``depth`` (V, 1, H, W) and ``normals`` (V, 3, H, W)
    float32 arrays, ``load_s`` and ``render_s``.
    """
    from ..render import render_gbuffer
    from ..scenes import as_mesh

    t0 = time.perf_counter()
    try:
        if task.path in _LAST_MESH:
            mesh = _LAST_MESH[task.path]
        else:
            mesh = as_mesh(task.path)
            _check_mesh(mesh, task.path)
            _LAST_MESH.clear()
            _LAST_MESH[task.path] = mesh = _recentred(mesh)
        mesh, centre, bounds = mesh
        if spec.cameras is not None:
            cams = [camera_from_dict(spec.cameras[v], f"camera {v}") for v in task.views]
        else:
            cams = view_cameras(bounds, spec.views, spec.width, spec.height, mode=spec.view_mode,
                                fov_deg=spec.fov, up=spec.up, elevation_deg=spec.elevation, seed=spec.seed,
                                views=task.views)  # this chunk's cameras only: linear in the views
        t1 = time.perf_counter()
        gb = render_gbuffer(mesh, [_shifted(c, -centre) for c in cams])
        t2 = time.perf_counter()
    except (ValueError, RuntimeError, FileNotFoundError, OSError, MemoryError) as e:
        msg = one_line(e)
        return {"error": msg if task.path in msg else f"mesh file {task.path}: {msg}"}
    return {"error": None, "vertices": np.asarray(mesh.vertices, np.float64), "faces": np.asarray(mesh.faces, np.int64),
            "centre": centre, "bounds": bounds, "cameras": [c.to_dict() for c in cams],
            "depth": gb.depth.numpy(), "normals": gb.normals.numpy(), "load_s": t1 - t0, "render_s": t2 - t1}


def _record(task, view, spec, status, error=None, files=None, radius=None, timings=None) -> dict:
    return record(spec, {"mesh": task.path, "view": view}, status, error, files, radius, timings)


def _ao(spec: BakeSpec, x, views, radius):
    """AO of one batch of views (B, 1, H, W), by the method the spec names, through the registry."""
    if spec.method == "reference":
        import torch

        from ..embree import EmbreeScene
        from ..methods.registry import METHODS, Inputs

        scene = EmbreeScene(x.mesh)  # one BVH for the chunk, not one per view
        # one seed per view, so a view's AO does not depend on which views share its batch
        with torch.no_grad():
            return torch.cat([METHODS["reference"](Inputs(mesh=scene, cameras=[c]), radius, spp=spec.spp,
                                                   seed=spec.seed + v) for v, c in zip(views, x.cameras)])
    if spec.device:
        x = x.to(spec.device)
    return registry_ao(spec, x, radius).cpu()


def shade_and_write(task: MeshTask, rendered: dict, spec: BakeSpec, out: str) -> list[dict]:
    """Stage 2 of a bake: AO of the rendered views as one batch, their files, one record per view.

    Files are written atomically; the records are returned for the caller to
    append to the manifest (after the files, so a listed view has its files).
    """
    import torch

    from ..camera import save_camera
    from ..checks import foreground
    from ..methods.registry import Inputs
    from ..scenes import trimesh

    if rendered["error"]:
        return [_record(task, v, spec, "failed", rendered["error"]) for v in task.views]
    radius = spec.radius.resolve(rendered["bounds"])
    cams = [camera_from_dict(c) for c in rendered["cameras"]]  # world frame: camera.json
    centre = rendered.get("centre", np.zeros(3))
    local = [_shifted(c, -centre) for c in cams]  # the frame ``vertices`` are in (see _recentred)
    depth = torch.from_numpy(rendered["depth"])
    normals = torch.from_numpy(rendered["normals"])
    seen = [bool(foreground(d).any()) for d in depth]  # an inf depth is no geometry (conventions)
    records = {v: _record(task, v, spec, "failed", f"mesh file {task.path}, view {v}: the camera sees no geometry",
                          radius=radius) for v, s in zip(task.views, seen) if not s}
    keep = [i for i, s in enumerate(seen) if s]
    if keep:
        mesh = trimesh.Trimesh(rendered["vertices"], rendered["faces"], process=False)
        K = torch.stack([cams[i].K for i in keep])
        t0 = time.perf_counter()
        try:
            x = Inputs(depth[keep], normals[keep], K, mesh, [local[i] for i in keep])
            ao = _ao(spec, x, [task.views[i] for i in keep], radius)
            error = None
        except (ValueError, RuntimeError, MemoryError) as e:
            error = f"mesh file {task.path}: AO failed: {one_line(e)}"
        ao_ms = (time.perf_counter() - t0) * 1e3 / len(keep)
        render_ms = rendered["render_s"] * 1e3 / len(task.views)
        for j, i in enumerate(keep):
            v = task.views[i]
            if error:
                records[v] = _record(task, v, spec, "failed", error, radius=radius)
                continue
            t1 = time.perf_counter()
            files = view_files(task.name, v, spec)
            try:
                write_images(out, files, ao[j, 0], normals[i], depth[i, 0])
                save_camera(cams[i], output_path(out, files["camera"]))
                checksums = file_checksums(out, files)  # what a resume and the shards verify
            except (OSError, ValueError) as e:  # a full disk, a read-only folder, an image the writer refuses
                records[v] = _record(task, v, spec, "failed", f"mesh file {task.path}, view {v}: writing under "
                                     f"{out} failed: {e}", radius=radius)
                continue
            timings = {"render": round(render_ms, 2), "ao": round(ao_ms, 2),
                       "write": round((time.perf_counter() - t1) * 1e3, 2)}
            records[v] = {**_record(task, v, spec, "ok", files=files, radius=radius, timings=timings),
                          "checksums": checksums}
    return [records[v] for v in task.views]


def chunk_tasks(tasks: list[MeshTask], batch: int) -> list[MeshTask]:
    return [MeshTask(t.path, t.name, t.views[i:i + batch]) for t in tasks for i in range(0, len(t.views), batch)]


def _worker_init():
    import torch

    torch.set_num_threads(1)  # a render worker needs no torch threads; the AO process has them


def _rendered_local(chunks, spec, workers):
    """(task, rendered) in order; rendering runs ``workers`` processes ahead (0: in this process)."""
    if workers == 0:
        for t in chunks:
            yield t, render_mesh(t, spec)
        return
    ctx = mp.get_context("spawn")  # no fork of a process holding threads and GL state
    pool = cf.ProcessPoolExecutor(workers, mp_context=ctx, initializer=_worker_init)
    pending = deque()
    todo = deque(chunks)
    try:
        while todo or pending:
            while todo and len(pending) < 2 * workers:
                t = todo.popleft()
                pending.append((t, pool.submit(render_mesh, t, spec)))
            t, fut = pending.popleft()
            try:
                yield t, fut.result()
            except cf.process.BrokenProcessPool:
                # a worker died (a crash in the GL driver or the mesh loader, or a spawned worker re-running a
                # caller's script that has no main guard): this mesh fails, the rest goes on
                yield t, {"error": f"mesh file {t.path}: the render worker died rendering it (a crash in the GL "
                                   "driver or the mesh loader; from a script, call bake under "
                                   "`if __name__ == \"__main__\":`, see docs/troubleshooting.md)"}
                pool.shutdown(wait=False, cancel_futures=True)
                todo.extendleft(reversed([p for p, _ in pending]))
                pending.clear()
                pool = cf.ProcessPoolExecutor(workers, mp_context=ctx, initializer=_worker_init)
    finally:
        pool.shutdown(wait=True, cancel_futures=True)


def default_workers(spec: BakeSpec) -> int:
    """Render processes when none are asked for: 0 (render in the AO process) on 2 cores or fewer, else 1.

    On 2 cores a render worker competes with the AO for both of them (llvmpipe
    rasterizes with its own threads, the kernels use torch's): measured, 4
    meshes x 16 views at 512x512, ``balanced``, 6.0-6.7 views/s without a
    worker against 5.4-5.6 with one. With more cores, or with the AO on a
    GPU, rendering the next mesh beside the AO of this one is what pays (not
    measured here: this project's machine has 2 cores and no GPU).
    """
    return 1 if device_kind(spec.device) == "cuda" or (os.cpu_count() or 1) > 2 else 0


def bake(inputs, out, spec: BakeSpec, *, workers: int | None = None, shard=(0, 1), webdataset: bool = False,
         progress: bool = True) -> dict:
    """Bake every view of every mesh in ``inputs`` into ``out`` (see the module doc and docs/datasets.md).

    Args:
        inputs: mesh files, folders (recursive) and globs.
        out: the output folder; the manifest and ``run.json`` live there.
        spec: what to compute (:class:`BakeSpec`).
        workers: render processes (0: render in this process; None: :func:`default_workers`).
        shard: (I, N): this run does inputs I, I + N, ... of the sorted list.
        webdataset: also write WebDataset tar shards of the done views.
        progress: a progress bar on stderr.

    Returns:
        The summary: ``ok``, ``failed``, ``skipped`` (already done), ``seconds``,
        ``views_per_s`` and ``stages_s`` (time in each stage).
    """
    out = os.fspath(out)
    workers = default_workers(spec) if workers is None else workers
    if workers < 0:
        raise ArgumentError("workers", "{arg} {workers}: expected >= 0", workers=workers)
    meshes, chunks, skipped = start_bake(inputs, out, spec, shard)
    log = RunLog("bake", sum(len(t.views) for t in chunks), skipped, progress)
    manifest = Manifest(out)
    for task, rendered in _rendered_local(chunks, spec, workers):
        log.add_time("load", rendered.get("load_s", 0.0))  # in the render workers (parallel to the rest)
        log.add_time("render", rendered.get("render_s", 0.0))
        for r in shade_and_write(task, rendered, spec, out):
            for stage in ("ao", "write"):
                log.add_time(stage, r["timings_ms"].get(stage, 0.0) / 1e3)
            manifest.append(r)
            log.done(r)
    if webdataset:
        write_bake_shards(out, meshes, shard, spec)
    return log.finish()


def start_bake(inputs, out, spec: BakeSpec, shard=(0, 1)):
    """What every engine does first: the shard's meshes (bad inputs fail here, before anything is
    written), ``run.json`` checked, dead writers' leftovers swept, and the chunks still to do.

    Returns:
        (meshes: (path, name) pairs, chunks: :class:`MeshTask` list, skipped: views already done)
    """
    meshes = shard_meshes(inputs, shard)
    check_run_settings(out, spec.settings())
    sweep_temporaries(out)
    tasks, skipped = plan_bake(meshes, out, spec)
    return meshes, chunk_tasks(tasks, spec.views_per_batch), skipped


def write_bake_shards(out, meshes, shard=(0, 1), spec: BakeSpec | None = None) -> list[str]:
    """The WebDataset shards of a bake's done views of ``meshes``, named by ``shard``.

    With ``spec``, a view is packed only if its record lists the files this bake writes for it.
    """
    from .shards import write_shards

    expected = None if spec is None else {(p, v): view_files(n, v, spec) for p, n in meshes for v in spec.view_ids}
    return write_shards(out, {p for p, _ in meshes}, "shard" if shard[1] == 1 else f"shard-{shard[0]}-of-{shard[1]}",
                        expected=expected)


def spec_from_args(args) -> BakeSpec:
    """A :class:`BakeSpec` from ``vsao bake``'s parsed arguments."""
    cams = None
    if args.cameras:
        cams = tuple(c.to_dict() for c in load_cameras(args.cameras))
    up = {"x": (1.0, 0.0, 0.0), "y": (0.0, 1.0, 0.0), "z": (0.0, 0.0, 1.0)}[args.up]
    return BakeSpec(radius=args.radius, views=args.views, width=args.width, height=args.height, method=args.method,
                    preset=args.preset, layers=args.layers, spp=args.spp, seed=args.seed,
                    formats=parse_formats(args.formats), view_mode=args.view_mode,
                    fov=args.fov, up=up, elevation=args.elevation, cameras=cams, device=args.device, batch=args.batch)
