"""``vsao bake --engine ray`` on a real local Ray cluster: the local engine's bytes, its resume, its errors.

One cluster (2 CPUs) serves the module; the CLI test's subprocess joins it
through ``RAY_ADDRESS``, so that path is covered too.
"""
import json
import os
import shutil
import subprocess
import sys
import threading
import time

import pytest

pytestmark = pytest.mark.xdist_group("test_ray_engine")  # one worker starts the module's cluster and bake

ray = pytest.importorskip("ray", reason="--engine ray needs ray[data] (pip install 'ray[data]')")
pytest.importorskip("ray.data", reason="--engine ray needs ray[data] (pip install 'ray[data]')")

from vsao_torch.dataset.bake import BakeSpec, bake  # noqa: E402
from vsao_torch.dataset.manifest import MANIFEST, Manifest  # noqa: E402
from vsao_torch.dataset.ray_engine import bake_ray  # noqa: E402
from vsao_torch.scenes import pybullet_data_path  # noqa: E402

from helpers import folder_bytes  # noqa: E402

MESHES = [pybullet_data_path("duck.obj"), pybullet_data_path("teddy2_VHACD_CHs.obj")]
# batch 2 of 3 views: two chunks per mesh, so a mesh's views come from several tasks and actor calls
SPEC = BakeSpec(radius="0.05x", views=3, width=64, height=64, up=(0.0, 0.0, 1.0), formats=("npy", "png"), batch=2)
WORKERS = 2  # render tasks at once, on the cluster's 2 CPUs


@pytest.fixture(scope="module")
def cluster():
    """A local Ray cluster for the module; yields its address for subprocesses."""
    ray.init(address="local", num_cpus=2, include_dashboard=False, logging_level="ERROR", log_to_driver=False)
    yield ray.get_runtime_context().gcs_address
    ray.shutdown()


@pytest.fixture(scope="module")
def local_out(tmp_path_factory):
    """The local engine's bake of MESHES (rendered in this process): what the Ray engine must match."""
    out = tmp_path_factory.mktemp("local")
    summary = bake(MESHES, out, SPEC, workers=0, webdataset=True, progress=False)
    assert summary["ok"] == 2 * SPEC.views and summary["failed"] == 0
    return out


def _tree(folder) -> dict:
    """Relative path -> bytes of every file but the manifest; the manifest as {(mesh, view): record sans timings}."""
    files = folder_bytes(folder, skip=(MANIFEST,))
    records = {k: {f: v for f, v in r.items() if f != "timings_ms"} for k, r in Manifest(folder).records().items()}
    return {"files": files, "records": records}


def _assert_same(ray_out, local_out):
    got, want = _tree(ray_out), _tree(local_out)
    assert sorted(got["files"]) == sorted(want["files"])
    assert [p for p in want["files"] if got["files"][p] != want["files"][p]] == []
    assert got["records"] == want["records"]
    m = Manifest(ray_out)
    listed = [p for r in m.records().values() for p in m.files(r)]
    assert len(listed) == 2 * SPEC.views * 7  # ao, depth, normals in npy and png; camera.json
    assert all(p in got["files"] for p in listed)


def test_outputs_are_the_local_engines_bytes(cluster, local_out, tmp_path):
    summary = bake_ray(MESHES, tmp_path, SPEC, workers=WORKERS, webdataset=True, progress=False)
    assert (summary["ok"], summary["failed"], summary["skipped"]) == (2 * SPEC.views, 0, 0)
    assert {"load", "render", "ao", "write"} <= set(summary["stages_s"])
    _assert_same(tmp_path, local_out)
    lines = open(tmp_path / MANIFEST).read().splitlines()
    assert len(lines) == 2 * SPEC.views  # one line per view, none twice


def _cli(out, *inputs) -> list[str]:
    return [sys.executable, "-m", "vsao_torch", "bake", *map(str, inputs), "--out", str(out), "--views", "3",
            "--width", "64", "--height", "64", "--up", "z", "--radius", "0.05x", "--formats", "npy,png",
            "--batch", "2", "--workers", "2", "--engine", "ray", "--quiet"]


def test_driver_killed_mid_run_resumes_through_the_cli_with_a_bad_mesh(cluster, local_out, tmp_path):
    """A CLI run SIGKILLed once its first lines are in, resumed by the CLI with a bad mesh added to the
    inputs: the bad mesh's views fail (exit 1, stderr, one failed line each), the others resume to the
    local engine's bytes."""
    out = tmp_path / "out"
    p = subprocess.Popen(_cli(out, *MESHES), env={**os.environ, "RAY_ADDRESS": cluster},
                         stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    manifest = out / MANIFEST
    deadline = time.monotonic() + 240
    while p.poll() is None and time.monotonic() < deadline and not (manifest.exists() and manifest.stat().st_size):
        time.sleep(0.05)
    p.kill()  # SIGKILL once the first chunk's lines are in
    p.wait()
    done = len(Manifest(out).records())
    assert 0 < done < 2 * SPEC.views, "the kill came too late to interrupt the run"
    bad = tmp_path / "bad.obj"
    bad.write_text("this is not a mesh\n")
    p = subprocess.run(_cli(out, bad, *MESHES) + ["--webdataset"], capture_output=True, text=True, timeout=300,
                       env={**os.environ, "RAY_ADDRESS": cluster})
    assert p.returncode == 1, p.stderr
    records = Manifest(out).records()
    assert sorted((os.path.basename(m), v, r["status"]) for (m, v), r in records.items()) == \
        [("bad.obj", v, "failed") for v in range(3)] + [(os.path.basename(m), v, "ok") for m in MESHES for v in range(3)]
    assert all(str(bad) in records[(str(bad), v)]["error"] for v in range(3))
    assert f"failed: mesh file {bad}" in p.stderr
    assert f"{2 * SPEC.views - done} ok, 3 failed; {done} already done" in p.stderr
    got, want = _tree(out), _tree(local_out)
    assert got["files"] == want["files"]  # the bad mesh wrote nothing
    assert {k: r for k, r in got["records"].items() if k[0] != str(bad)} == want["records"]


@ray.remote(num_cpus=0)
class _HeldWrite:
    """A Ray worker caught mid-write, as a killed driver's AO actor is until Ray kills it too."""

    def start(self, path: str) -> str:
        from vsao_torch.io import atomic_path

        self._write = atomic_path(path)  # entered, never left: the temporary file stays
        tmp = self._write.__enter__()
        open(tmp, "wb").write(b"half")
        return tmp


def test_resume_after_lost_files_a_cut_manifest_and_a_ray_worker_killed_during_it(cluster, local_out, tmp_path):
    """A folder the local engine made (the engines resume each other's runs), with a file listed ok gone
    and the last manifest line cut mid-way (as a kill leaves it): both views redone, the rest skipped.

    Issue 21 in the same resume: the resume's sweep saw a killed driver's actor still alive and kept its
    file; the actor died a moment later and the file stayed in the output. Here a Ray worker holds one (for
    the cut view's AO) and is killed a second into the resume, after start_bake's sweep."""
    out = tmp_path / "out"
    shutil.copytree(local_out, out)
    lines = open(out / MANIFEST, "rb").read().splitlines(keepends=True)
    first, last = json.loads(lines[0]), json.loads(lines[-1])
    os.remove(out / first["files"]["ao"][1])  # listed ok, a file gone: redone
    with open(out / MANIFEST, "wb") as f:  # the last line cut mid-way, as a kill leaves it: redone
        f.write(b"".join(lines[:-1]) + lines[-1][: len(lines[-1]) // 2])
    shutil.rmtree(out / "webdataset")
    holder = _HeldWrite.remote()
    tmp = ray.get(holder.start.remote(str(out / last["files"]["ao"][0])))
    assert os.path.exists(tmp) and f"-{os.getpid()}-" not in tmp  # named for the worker's pid, not ours
    killer = threading.Timer(1.0, ray.kill, (holder,))
    killer.start()
    try:
        summary = bake_ray(MESHES, out, SPEC, workers=WORKERS, webdataset=True, progress=False)
    finally:
        killer.join()
    assert (summary["ok"], summary["failed"], summary["skipped"]) == (2, 0, 2 * SPEC.views - 2)
    assert {(r["mesh"], r["view"]) for r in map(json.loads, open(out / MANIFEST).read().splitlines()[-2:])} == \
        {(first["mesh"], first["view"]), (last["mesh"], last["view"])}
    assert not os.path.exists(tmp)
    _assert_same(out, local_out)
    again = bake_ray(MESHES, out, SPEC, workers=WORKERS, progress=False)  # all done: no Ray work at all
    assert (again["ok"], again["failed"], again["skipped"]) == (0, 0, 2 * SPEC.views)


def _descends_from(pid: int, ancestor: int) -> bool:
    while pid > 1:
        try:
            with open(f"/proc/{pid}/status") as f:
                pid = int(next(line for line in f if line.startswith("PPid:")).split()[1])
        except (OSError, StopIteration, ValueError):
            return False
        if pid == ancestor:
            return True
    return False


def _kill_render_workers(stop: threading.Event, killed: list):
    """SIGKILL every process of this test's cluster while it runs a render task (Ray titles it so)."""
    while not stop.is_set():
        for p in filter(str.isdigit, os.listdir("/proc")):
            try:
                title = open(f"/proc/{p}/cmdline", "rb").read()
            except OSError:
                continue
            if title.startswith(b"ray::MapBatches(_render_chunks)") and _descends_from(int(p), os.getpid()):
                try:
                    os.kill(int(p), 9)
                    killed.append(int(p))
                except ProcessLookupError:
                    pass
        time.sleep(0.01)


@pytest.mark.skipif(not os.path.isdir("/proc"), reason="finds the render workers through /proc")
def test_a_render_worker_killed_on_every_try_fails_its_views_and_resumes(cluster, local_out, tmp_path):
    stop, killed = threading.Event(), []
    killer = threading.Thread(target=_kill_render_workers, args=(stop, killed))
    killer.start()
    try:
        summary = bake_ray(MESHES, tmp_path, SPEC, workers=WORKERS, progress=False)
    finally:
        stop.set()
        killer.join()
    assert killed, "no render worker was seen running"
    # the run ended (no retrying forever); a chunk fails when both its tries were killed (one may slip through)
    assert summary["failed"] >= 1 and summary["ok"] + summary["failed"] == 2 * SPEC.views
    failed = [r for r in Manifest(tmp_path).records().values() if r["status"] != "ok"]
    assert len(failed) == summary["failed"]
    assert all("the Ray task rendering or shading it failed" in r["error"] for r in failed)
    again = bake_ray(MESHES, tmp_path, SPEC, workers=WORKERS, webdataset=True, progress=False)
    assert (again["ok"], again["failed"], again["skipped"]) == (summary["failed"], 0, summary["ok"])
    _assert_same(tmp_path, local_out)


def test_workers_must_be_positive(tmp_path):
    with pytest.raises(ValueError, match="^workers 0: "):  # the argument's name; the CLI says --workers
        bake_ray(MESHES, tmp_path, SPEC, workers=0)
    assert not os.listdir(tmp_path)  # refused before anything is written
