"""``vsao bake --engine ray``: the bake of :mod:`vsao_torch.dataset.bake` on Ray Data.

The same two stages as the local engine, placed by Ray::

    chunks (one row each) -> render_mesh in Ray tasks (num_cpus=1, ``workers`` at once)
        -> shade_and_write in actors (one per GPU with ``--device cuda``, else one per node)
        -> records streamed to the driver, which appends them to the manifest

Why it writes the same bytes and resumes the same way: planning (shard,
settings check, what is done), the two stage functions and the manifest are
the local engine's; only the driver appends manifest lines, each after the
actor that wrote its files has returned, so a driver killed at any moment
leaves a folder the local engine, or this one, resumes.

Why a rendered chunk travels as one pickled ``large_binary`` value, not as
Ray's tensor columns: it is a dict of arrays whose shapes differ from mesh to
mesh (vertices, faces), with camera dicts, and a failed render has none of
them; as bytes it needs no schema and comes back exactly as it left. Tensor
columns moved a 16-view 512x512 chunk about 0.1 s faster (a few ms a view,
1-3 % of a view's render and AO on 2 cores; docs/measurements.md), not worth the
conversions both ways.

On a cluster (``RAY_ADDRESS``): the package must be installed on every node,
and the inputs and ``--out`` must be paths every node sees (a shared file
system), as the actors write there and the driver reads the manifest there.
"""
from __future__ import annotations

import json
import logging
import os
import pickle
import time
import warnings

from ..errors import ArgumentError
from .bake import BakeSpec, MeshTask, render_mesh, shade_and_write, start_bake, write_bake_shards
from .manifest import Manifest, RunLog, device_kind, sweep_temporaries

__all__ = ["bake_ray"]

#: Reruns of a render task whose worker process died (a lost node): a mesh that
#: kills the GL driver or the loader twice fails instead of being retried forever
#: (Ray Data's default for tasks).
RENDER_RETRIES = 1
#: The same for a chunk whose AO actor died (it is restarted for the next chunk).
SHADE_RETRIES = 1
#: CPUs an AO actor reserves: it is one process; with ``device`` cpu its torch
#: and numba threads use every core of its node, as the local engine's AO
#: process does beside its render workers.
SHADE_CPUS = 1
#: How long a run waits, once connected, for this host's temporary files whose
#: writers are alive: a killed driver's AO actor lives on until Ray kills it
#: (a fraction of a second), and its half-written file is deleted then.
DEAD_WRITER_WAIT_S = 30.0


def _connect() -> bool:
    """Connect to ``RAY_ADDRESS``, or start a local cluster; True when this call did (and must shut it down)."""
    import ray

    if ray.is_initialized():  # the caller's own session: use it, leave it running
        return False
    # workers' output stays in the Ray logs: the run's own bar and failure lines are its report
    quiet = {"logging_level": logging.ERROR, "log_to_driver": False}
    address = os.environ.get("RAY_ADDRESS")
    if address:
        try:
            ray.init(address=address, **quiet)
        except ConnectionError as e:
            raise RuntimeError(f"RAY_ADDRESS={address}: no Ray cluster answered there ({e})") from None
    else:
        ray.init(num_cpus=os.cpu_count(), include_dashboard=False, **quiet)
    return True


def _task(row) -> MeshTask:
    return MeshTask(str(row["path"]), str(row["name"]), [int(v) for v in row["views"]])


def _render_chunks(batch, spec: BakeSpec):
    """Stage 1 in a Ray task: each chunk's G-buffers, pickled, as a ``large_binary`` column (no 2 GB cap)."""
    import pyarrow as pa

    blobs = [pickle.dumps(render_mesh(_task(row), spec), protocol=pickle.HIGHEST_PROTOCOL)
             for row in batch.to_pylist()]
    return batch.append_column("rendered", pa.array(blobs, pa.large_binary()))


class _ShadeWriter:
    """Stage 2 in a Ray actor: AO of each rendered chunk, its files, its records (as JSON text).

    Args:
        spec: the bake's settings.
        out: the output folder (as every node sees it).
    """

    def __init__(self, spec: BakeSpec, out: str):
        import torch

        if device_kind(spec.device) != "cuda":
            # Ray caps an actor's torch threads at the CPUs it reserved; the AO uses its node's cores
            torch.set_num_threads(os.cpu_count())
        self.spec, self.out = spec, out

    def __call__(self, batch):
        import pyarrow as pa

        out = {"id": [], "records": [], "load_s": [], "render_s": []}
        blobs = batch["rendered"].combine_chunks()
        for k, row in enumerate(batch.drop_columns(["rendered"]).to_pylist()):
            rendered = pickle.loads(blobs[k].as_buffer())  # from the object store's memory, not a copy
            records = shade_and_write(_task(row), rendered, self.spec, self.out)
            out["id"].append(row["id"])
            out["records"].append(json.dumps(records))  # nested, of varying keys: JSON, not Arrow structs
            out["load_s"].append(rendered.get("load_s", 0.0))
            out["render_s"].append(rendered.get("render_s", 0.0))
        return pa.table(out)


def _actor_args(spec: BakeSpec) -> dict:
    """``map_batches`` arguments for the AO actors: one per GPU, or one per node on CPU."""
    import ray
    from ray.data import ActorPoolStrategy

    if device_kind(spec.device) == "cuda":
        gpus = int(ray.cluster_resources().get("GPU", 0))
        if gpus < 1:
            raise ArgumentError("device", "{arg} {device}: the Ray cluster has no GPUs; use {arg} cpu",
                                device=spec.device)
        return {"compute": ActorPoolStrategy(size=gpus), "num_gpus": 1, "num_cpus": SHADE_CPUS}
    # Ray Data spreads actors over nodes by default
    nodes = sum(1 for n in ray.nodes() if n.get("Alive") and n.get("Resources", {}).get("CPU", 0) >= SHADE_CPUS)
    return {"compute": ActorPoolStrategy(size=max(1, nodes)), "num_cpus": SHADE_CPUS}


def _died(task: MeshTask, spec: BakeSpec) -> list[dict]:
    """Failed records for a chunk that never came back."""
    error = (f"mesh file {task.path}: the Ray task rendering or shading it failed (its worker died on "
             f"{RENDER_RETRIES + 1} tries, or it raised; see the Ray logs)")
    return shade_and_write(task, {"error": error}, spec, "")  # a failed render: records only, no files


def bake_ray(inputs, out, spec: BakeSpec, *, workers: int | None = None, shard=(0, 1), webdataset: bool = False,
             progress: bool = True) -> dict:
    """:func:`~vsao_torch.dataset.bake.bake` on Ray Data: the same outputs, manifest and summary.

    Connects to the cluster at ``RAY_ADDRESS`` if set, else starts a local one
    (every core, no dashboard) for the run and shuts it down after; a Ray
    session already open in this process is used and left open.

    Args:
        inputs: mesh files, folders (recursive) and globs.
        out: the output folder (on a cluster, a path every node sees).
        spec: what to compute (:class:`~vsao_torch.dataset.bake.BakeSpec`).
        workers: render tasks at once (each in its own process, with its own GL context); >= 1.
        shard: (I, N): this run does inputs I, I + N, ... of the sorted list.
        webdataset: also write WebDataset tar shards of the done views.
        progress: a progress bar on stderr (views/s and ETA).

    Returns:
        The summary, as :func:`~vsao_torch.dataset.bake.bake`'s; ``stages_s``
        also holds ``ray start`` (connecting to or starting the cluster).
    """
    out = os.fspath(out)
    workers = 1 if workers is None else workers
    if workers < 1:
        raise ArgumentError("workers", "{arg} {workers}: --engine ray renders in Ray tasks; expected >= 1",
                            workers=workers)
    meshes, chunks, skipped = start_bake(inputs, out, spec, shard)
    log = RunLog("bake", sum(len(t.views) for t in chunks), skipped, progress)
    if chunks:
        t0 = time.perf_counter()
        started = _connect()
        log.add_time("ray start", time.perf_counter() - t0)
        try:
            # start_bake's sweep kept the files of a killed driver's actors still alive then (issue 21)
            sweep_temporaries(out, wait_s=DEAD_WRITER_WAIT_S)
            _run(chunks, out, spec, workers, log)
        finally:
            if started:
                import ray

                ray.shutdown()
        sweep_temporaries(out)  # one such actor may have started another file before it was killed
    if webdataset:
        write_bake_shards(out, meshes, shard, spec)
    return log.finish()


def _run(chunks: list[MeshTask], out: str, spec: BakeSpec, workers: int, log: RunLog) -> None:
    """The pipeline; appends each chunk's records to the manifest once the chunk's files are written."""
    import ray.data
    from ray.data import TaskPoolStrategy

    rows = [{"id": i, "path": t.path, "name": t.name, "views": list(t.views)} for i, t in enumerate(chunks)]
    ds = ray.data.from_items(rows, override_num_blocks=len(rows))  # one chunk per block, so per task
    ctx = ds.context
    ctx.enable_progress_bars = False  # the run's own bar counts views
    ctx.print_on_execution_start = False
    ctx.max_errored_blocks = -1  # a chunk whose task fails for good fails below; the run goes on
    with warnings.catch_warnings():
        # Ray 2.60 bounds the retries of a task whose worker died only through these remote args
        # (deprecated for 2.64; its default retries forever, so a mesh that crashes the GL driver would hang the run)
        warnings.filterwarnings("ignore", message=".*ray_remote_args.*is deprecated")
        ds = ds.map_batches(_render_chunks, fn_kwargs={"spec": spec}, batch_size=1, batch_format="pyarrow",
                            compute=TaskPoolStrategy(size=workers), num_cpus=1, max_retries=RENDER_RETRIES)
        ds = ds.map_batches(_ShadeWriter, fn_constructor_kwargs={"spec": spec, "out": out}, batch_size=1,
                            batch_format="pyarrow", max_task_retries=SHADE_RETRIES, **_actor_args(spec))
    manifest = Manifest(out)
    came = set()
    data_log = logging.getLogger("ray.data")
    level = data_log.level
    data_log.setLevel(logging.ERROR)  # Ray Data's notes on execution; a failed chunk is reported below
    try:
        for row in ds.iter_rows():
            came.add(row["id"])
            log.add_time("load", row["load_s"])  # in the render tasks, in parallel
            log.add_time("render", row["render_s"])
            for r in json.loads(row["records"]):
                for stage in ("ao", "write"):  # in the actors
                    log.add_time(stage, r["timings_ms"].get(stage, 0.0) / 1e3)
                manifest.append(r)
                log.done(r)
    finally:
        data_log.setLevel(level)
    for i in sorted(set(range(len(chunks))) - came):
        for r in _died(chunks[i], spec):
            manifest.append(r)
            log.done(r)
