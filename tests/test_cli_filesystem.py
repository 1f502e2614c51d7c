"""Filesystem failures and unreadable camera files through the real ``vsao`` command (issue 21): each
is one line on stderr naming the path and what to do (never a traceback), exit 1 for the filesystem
(exit 2 for a bad camera or intrinsics file, as for every bad argument), what was written before
stays as it was, nothing is written outside ``--out``, and the manifest never holds half a line.

The filesystems are real: a file size limit (``RLIMIT_FSIZE``, which any user can set on a child
process: a write past it fails with EFBIG, as a full disk fails with ENOSPC) runs everywhere; a
small tmpfs, filled up or remounted read-only, where the tests may mount one (root).
"""
import errno
import json
import os
import resource
import shutil
import signal
import subprocess
import tarfile
from types import SimpleNamespace

import numpy as np
import pytest
import trimesh

from helpers import folder_bytes, manifest_lines, run_vsao

#: The module-scoped fixtures run once: every test of this module on one xdist worker (--dist loadgroup).
pytestmark = pytest.mark.xdist_group("test_cli_filesystem")

TINY = ["--views", "1", "--width", "32", "--height", "24", "--radius", "0.5", "--layers", "depth", "--workers", "0",
        "--quiet"]


def boxes(folder, names=("a", "b", "c")):
    """Small meshes with names of one length (so their manifest lines have about one length)."""
    os.makedirs(folder, exist_ok=True)
    for i, n in enumerate(names):
        trimesh.creation.box((1.0, 0.6 + 0.1 * i, 0.8)).export(os.path.join(folder, f"{n}.obj"))
    return [os.path.join(folder, f"{n}.obj") for n in names]


def bake(out, *inputs, extra=(), **kw):
    return run_vsao("bake", *inputs, "--out", out, *TINY, *extra, **kw)


def here(capsys, *args):
    """``vsao ARGS...`` through the command's own ``main`` in this process, as ``run_vsao(check=False)``
    returns it (returncode, stderr): the same parser, dispatch and error handling without a process's
    ~2 s of imports. Every failure checked this way has its exit code and stderr line also checked in a
    real subprocess (each test keeps one); a size limit needs one (its ``preexec_fn``)."""
    from vsao_torch.cli import main

    capsys.readouterr()
    code = main([str(a) for a in args])
    return SimpleNamespace(returncode=code, stderr=capsys.readouterr().err)


def bake_here(capsys, out, *inputs, extra=()):
    return here(capsys, "bake", *inputs, "--out", out, *TINY, *extra)


def done_here(r):
    """An in-process run that exited 0 (as ``run_vsao``'s check)."""
    assert r.returncode == 0, r.stderr
    return r


@pytest.fixture(scope="module")
def meshes(tmp_path_factory):
    return boxes(tmp_path_factory.mktemp("in"))


@pytest.fixture(scope="module")
def clean_a(meshes, tmp_path_factory):
    """A folder where mesh a is baked (each test bakes into a copy: one subprocess fewer per test)."""
    out = tmp_path_factory.mktemp("clean") / "o"
    bake(out, meshes[0])
    return out


def size_limit(nbytes):
    """A child's ``preexec_fn``: no file it writes grows past ``nbytes`` (EFBIG; SIGXFSZ ignored, as Python does)."""
    def limit():
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, (nbytes, nbytes))
    return limit


def one_line_error(r, code, *names, after=()):
    """The command failed with ``code`` and said so in one line holding every one of ``names``
    (after lines starting with each of ``after``: a run's summary line)."""
    assert r.returncode == code, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 + len(after) and "Traceback" not in r.stderr, r.stderr
    assert all(line.startswith(a) for line, a in zip(lines, after)), r.stderr
    for n in names:
        assert str(n) in lines[-1], lines[-1]
    return lines[-1]


def tree(folder):
    """Every path under ``folder`` (folders and files), relative."""
    out = set()
    for root, dirs, files in os.walk(folder):
        out |= {os.path.relpath(os.path.join(root, f), folder) for f in dirs + files}
    return out


def no_temporaries(folder):
    return not [p for p in tree(folder) if os.path.basename(p).startswith(".tmp-")]


# ---- a file where a folder should be, a folder where a file should be --------------------------

def test_out_a_file_or_below_a_file_is_one_line(tmp_path, meshes, capsys):
    a = meshes[0]
    afile = tmp_path / "afile"
    afile.write_bytes(b"keep me")
    before = tree(tmp_path)
    for out, reason, run in ((afile, "a file where a folder is needed", bake(afile, a, check=False)),  # real
                             (afile / "sub", "a file on this path where a folder is needed",
                              bake_here(capsys, afile / "sub", a))):
        line = one_line_error(run, 1, f"--out {out}", reason, "nothing was written")
        assert "move it away or give another path" in line
    assert afile.read_bytes() == b"keep me" and tree(tmp_path) == before


def test_summary_a_folder_or_below_a_file_is_refused_before_the_run(tmp_path, meshes, capsys):
    a = meshes[0]
    out, folder, afile = tmp_path / "o", tmp_path / "summaries", tmp_path / "afile"
    folder.mkdir()
    afile.write_bytes(b"keep me")
    before = tree(tmp_path)
    one_line_error(bake(out, a, extra=["--summary", folder], check=False), 1, f"--summary {folder}",
                   "Is a directory", "give a file's path")
    one_line_error(bake_here(capsys, out, a, extra=["--summary", afile / "s.json"]), 1, afile,
                   "a file on this path where a folder is needed")
    # refused before the run: nothing baked, no temporary file beside the folder (it went to its parent)
    assert tree(tmp_path) == before and afile.read_bytes() == b"keep me"


def test_summary_that_cannot_be_written_after_the_run_names_it_and_keeps_the_run(tmp_path, meshes, clean_a):
    """The summary is the run's last write; failing it (here past a size limit) loses nothing baked."""
    a = meshes[0]
    out, summary = tmp_path / "o", tmp_path / "s.json"
    shutil.copytree(clean_a, out)
    before = folder_bytes(out, skip=())
    pad = {"pad": "x" * 4000}  # a summary past the limit: the run's own files were written before, unlimited
    summary.write_text(json.dumps(pad))
    r = bake(out, a, extra=["--summary", summary], check=False, preexec_fn=size_limit(100))
    one_line_error(r, 1, f"--summary {summary}", "File too large", "only the summary is not written",
                   after=["vsao bake: 0 views processed"])
    assert json.loads(summary.read_text()) == pad  # the old summary, whole (it is replaced atomically or not at all)
    assert folder_bytes(out, skip=()) == before and no_temporaries(tmp_path)


# ---- a file size limit (EFBIG: the full-disk path, for any user) ---------------------------------

def test_manifest_append_past_a_size_limit_leaves_no_half_line_and_says_where_it_stopped(tmp_path, meshes, clean_a,
                                                                                         capsys):
    a, b, c = meshes
    out = tmp_path / "o"
    shutil.copytree(clean_a, out)
    line = (out / "manifest.jsonl").read_bytes()
    # a manifest larger than any one view's file, then room for one more record but not two
    (out / "manifest.jsonl").write_bytes(line * 10)
    before = (out / "manifest.jsonl").read_bytes()
    files_a = folder_bytes(out)
    r = bake(out, a, b, c, check=False, preexec_fn=size_limit(len(before) + len(line) * 3 // 2))
    msg = one_line_error(r, 1, out / "manifest.jsonl", "File too large", f"before recording {c} view 0",
                         "after recording 1 view(s)", "the same command resumes")
    assert "Errno" not in msg
    after = (out / "manifest.jsonl").read_bytes()
    assert after.startswith(before) and after.endswith(b"\n") and after.count(b"\n") == before.count(b"\n") + 1
    recs = manifest_lines(out)  # every line whole JSON: nothing of c's record was left
    assert recs[-1]["mesh"] == b and recs[-1]["status"] == "ok"
    assert {k: v for k, v in folder_bytes(out).items() if k in files_a} == files_a and no_temporaries(out)
    # with the limit gone the same command resumes: c only, a and b left as they were
    done = folder_bytes(out)
    r = done_here(bake_here(capsys, out, a, b, c))
    assert "1 ok, 0 failed; 2 already done" in r.stderr
    assert {k: v for k, v in folder_bytes(out).items() if k in done and not k.startswith("c/")} == \
        {k: v for k, v in done.items() if not k.startswith("c/")}
    assert [x["mesh"] for x in manifest_lines(out)[-1:]] == [c]


def test_vsao_ao_manifest_append_past_a_size_limit_says_which_map_it_stopped_at(tmp_path, capsys):
    maps, out = tmp_path / "maps", tmp_path / "o"
    maps.mkdir()
    for n in ("m1", "m2"):
        np.save(maps / f"{n}.npy", np.full((24, 32), 2.0, np.float32))
    out.mkdir()
    pad = json.dumps({"depth": "pad", "view": 0, "status": "failed", "error": "pad", "files": {}}) + "\n"
    (out / "manifest.jsonl").write_text(pad * 100)  # larger than a map's AO file
    before = (out / "manifest.jsonl").read_bytes()
    args = ["ao", maps, "--out", out, "--radius", "0.5", "--fx", "30", "--fy", "30", "--cx", "16", "--cy", "12",
            "--quiet"]
    r = run_vsao(*args, check=False, preexec_fn=size_limit(len(before) + 10))
    one_line_error(r, 1, out / "manifest.jsonl", "File too large", f"before recording {maps / 'm1.npy'},",
                   "after recording 0 map(s)")
    assert (out / "manifest.jsonl").read_bytes() == before and no_temporaries(out)
    assert "2 ok, 0 failed" in done_here(here(capsys, *args)).stderr


def test_shard_writer_past_a_size_limit_is_one_line_and_leaves_no_partial_shard(tmp_path, meshes, capsys):
    a, b, c = meshes
    out = tmp_path / "o"
    done_here(bake_here(capsys, out, a, b, c))
    before = folder_bytes(out, skip=())
    r = bake(out, a, b, c, extra=["--webdataset"], check=False, preexec_fn=size_limit(20000))
    one_line_error(r, 1, out / "webdataset" / "shard-000000.tar", "File too large",
                   "0 WebDataset shard(s) written", "every view done so far is recorded")
    assert folder_bytes(out, skip=()) == before and no_temporaries(out)  # no shard, whole or partial
    done_here(bake_here(capsys, out, a, b, c, extra=["--webdataset"]))
    with tarfile.open(out / "webdataset" / "shard-000000.tar") as t:
        assert len([m for m in t.getnames() if m.endswith(".ao.npy")]) == 3


# ---- a real full disk and a real read-only filesystem (a tmpfs; mounting one needs root) --------

@pytest.fixture
def tmpfs(tmp_path):
    """(mount point, remount(options)) of a 256 KiB tmpfs under tmp_path, unmounted after the test."""
    mnt = tmp_path / "fs"
    mnt.mkdir()
    if os.geteuid() != 0 or not shutil.which("mount"):
        pytest.skip("mounting a tmpfs to fill up or make read-only needs root; the same code path is tested "
                    "through a file size limit (test_*_past_a_size_limit_*)")
    p = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=256k", "tmpfs", str(mnt)], capture_output=True, text=True)
    if p.returncode:
        pytest.skip(f"mount -t tmpfs failed here ({p.stderr.strip()}); the same code path is tested through a "
                    f"file size limit (test_*_past_a_size_limit_*)")

    def remount(options):
        subprocess.run(["mount", "-o", f"remount,{options}", str(mnt)], check=True)

    try:
        yield mnt, remount
    finally:
        subprocess.run(["umount", "-l", str(mnt)], check=False)


def test_full_disk_keeps_the_manifest_whole_and_a_rerun_with_space_completes(tmpfs, meshes, clean_a, capsys):
    mnt, remount = tmpfs
    a, b, _ = meshes
    out = mnt / "o"
    shutil.copytree(clean_a, out)
    files_a = folder_bytes(out)
    # fill the disk with short records of another input, so no record of a view fits after them
    pad = (json.dumps({"mesh": "pad", "view": 0, "status": "failed", "error": "pad", "files": {}}) + "\n").encode()
    fd = os.open(out / "manifest.jsonl", os.O_WRONLY | os.O_APPEND)
    try:
        while True:
            size = os.fstat(fd).st_size
            if os.write(fd, pad) < len(pad):
                os.ftruncate(fd, size)
                break
    except OSError as e:
        assert e.errno == errno.ENOSPC
        os.ftruncate(fd, size)
    finally:
        os.close(fd)
    before = (out / "manifest.jsonl").read_bytes()
    r = bake(out, a, b, check=False)
    one_line_error(r, 1, out / "manifest.jsonl", "No space left on device", "the disk is full", "free space",
                   f"before recording {b} view 0", "after recording 0 view(s)")
    assert (out / "manifest.jsonl").read_bytes() == before and no_temporaries(out)
    assert {k: v for k, v in folder_bytes(out).items() if k in files_a} == files_a
    remount("size=4m")
    r = done_here(bake_here(capsys, out, a, b))
    assert "1 ok, 0 failed; 1 already done" in r.stderr
    assert manifest_lines(out)[-1]["mesh"] == b  # every line whole JSON
    assert {k: v for k, v in folder_bytes(out).items() if k in files_a} == files_a


def test_read_only_filesystem_is_one_line_and_loses_nothing(tmpfs, meshes, clean_a, capsys):
    mnt, remount = tmpfs
    a, b, _ = meshes
    out = mnt / "o"
    shutil.copytree(clean_a, out)
    before = folder_bytes(out, skip=())
    remount("ro")
    one_line_error(bake_here(capsys, mnt / "new", a), 1, f"--out {mnt / 'new'}", "Read-only file system",
                   "give a path on a writable one", "nothing was written")
    one_line_error(bake(out, a, b, check=False), 1, out / "manifest.jsonl", "Read-only file system",
                   f"before recording {b} view 0")
    remount("rw")
    assert folder_bytes(out, skip=()) == before and tree(mnt) == {"o"} | {f"o/{p}" for p in tree(out)}
    done_here(bake_here(capsys, out, a, b))
    assert manifest_lines(out)[-1]["mesh"] == b


def test_read_only_folder_by_permissions_is_one_line(tmp_path, meshes, clean_a):
    if os.geteuid() == 0:
        pytest.skip("root writes through permission bits; a read-only filesystem is tested on a real tmpfs "
                    "(test_read_only_filesystem_is_one_line_and_loses_nothing)")
    a, b, _ = meshes
    out = tmp_path / "o"
    shutil.copytree(clean_a, out)
    before = folder_bytes(out, skip=())
    paths = [out / p for p in tree(out)] + [out]
    for p in paths:
        os.chmod(p, 0o555 if os.path.isdir(p) else 0o444)
    try:
        one_line_error(bake(out, a, b, check=False), 1, out / "manifest.jsonl", "Permission denied",
                       "make it writable or give another path")
    finally:
        for p in paths:
            os.chmod(p, 0o755 if os.path.isdir(p) else 0o644)
    assert folder_bytes(out, skip=()) == before


# ---- camera and intrinsics files -----------------------------------------------------------------

def camera(**patch):
    pose = np.eye(4)
    pose[2, 3] = 3.0
    return {"width": 32, "height": 24, "fx": 30.0, "fy": 30.0, "cx": 16.0, "cy": 12.0, "znear": 0.1, "zfar": 10.0,
            "cam_to_world": pose.tolist(), **patch}


def sheared():
    m = np.eye(4)
    m[0, 1], m[2, 3] = 0.3, 3.0
    return m.tolist()


def scaled():
    m = np.diag([1.2, 1.2, 1.2, 1.0])
    m[2, 3] = 3.0
    return m.tolist()


@pytest.mark.parametrize("content,says", [
    (b"\x00\x01\xff\xfe", "not a text file (byte 2 is not UTF-8); expected a camera.json object"),
    (json.dumps([camera(), camera(width=True)]).encode(), "camera 1: 'width' must be a positive integer, got True"),
    (json.dumps(camera(cam_to_world=sheared())).encode(), "camera 0: 'cam_to_world' must be a rigid pose"),
])
def test_bad_cameras_file_names_the_file_and_what_was_expected(tmp_path, meshes, content, says, capsys):
    a = meshes[0]
    cams = tmp_path / "cams.json"
    cams.write_bytes(content)
    args = ["bake", a, "--out", tmp_path / "o", "--radius", "0.5", "--cameras", cams, "--quiet"]
    # the first case through a real process (exit 2, one stderr line), the others through main in this one
    r = run_vsao(*args, check=False) if content.startswith(b"\x00") else here(capsys, *args)
    one_line_error(r, 2, f"--cameras {cams}", says)
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("content,says", [
    (b"0 0 16\n0 0 12\n0 0 1\n", "'fx' must be a positive focal length in pixels, got 0.0"),
    (b"\x00\x01\xff\xfe", "not a text file (byte 2 is not UTF-8); expected a camera.json, a JSON object"),
    (b'{"fx": true, "fy": 30, "cx": 16, "cy": 12}', "fx, fy, cx, cy must be numbers, got fx=True"),
])
def test_bad_intrinsics_file_names_the_file_and_what_was_expected(tmp_path, content, says, capsys):
    np.save(tmp_path / "d.npy", np.full((24, 32), 2.0, np.float32))
    k = tmp_path / "K.txt"
    k.write_bytes(content)
    args = ["ao", tmp_path / "d.npy", "--out", tmp_path / "o", "--radius", "0.5", "--intrinsics", k, "--quiet"]
    # one case through a real process (exit 2, one stderr line), the others through main in this one
    r = run_vsao(*args, check=False) if content.startswith(b"\x00") else here(capsys, *args)
    one_line_error(r, 2, f"--intrinsics {k}", says)
    assert not (tmp_path / "o").exists()


def test_camera_values_have_their_json_types_and_poses_are_rigid(tmp_path):
    """The checks behind the command's, on the library's reader (cheap: no subprocess)."""
    from vsao_torch.camera import RIGID_TOLERANCE, Camera, camera_from_dict, load_camera

    (tmp_path / "bin.json").write_bytes(b"\x00\x01\xff\xfe")
    for p, says in ((tmp_path / "bin.json", "not a text file"), (tmp_path, "not readable")):
        with pytest.raises(ValueError, match=f"camera file {p}: {says}.*; expected a camera.json object"):
            load_camera(p)

    assert camera_from_dict(camera()).width == 32
    reflected = np.diag([-1.0, 1, 1, 1])
    bad = {"width": 32.0, "height": 0, "fx": "30", "fy": 10 ** 400, "cx": None, "cy": float("nan"),
           "zfar": float("inf"), "cam_to_world": reflected.tolist()}
    for k, v in bad.items():
        with pytest.raises(ValueError, match=f"where: '{k}'"):
            camera_from_dict(camera(**{k: v}), "where")
    with pytest.raises(ValueError, match="4x4 list of numbers"):
        camera_from_dict(camera(cam_to_world=[[1, 0, 0], [0, 1, 0], [0, 0, 1]]), "where")
    with pytest.raises(ValueError, match="4x4 list of numbers"):
        camera_from_dict(camera(cam_to_world=[[True, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]), "where")
    # a rotation printed with 6 significant digits is rigid; a scale past the tolerance is not
    c = np.cos(0.3)
    rot = [[round(c, 6), round(-np.sin(0.3), 6), 0, 0], [round(np.sin(0.3), 6), round(c, 6), 0, 0], [0, 0, 1, 3],
           [0, 0, 0, 1]]
    camera_from_dict(camera(cam_to_world=rot))
    for pose in (sheared(), scaled()):
        with pytest.raises(ValueError, match="where: 'cam_to_world' must be a rigid pose"):
            camera_from_dict(camera(cam_to_world=pose), "where")
    with pytest.raises(ValueError, match="rigid"):
        Camera(32, 24, 30, 30, 16, 12, cam_to_world=np.diag([1 + 2 * RIGID_TOLERANCE, 1, 1, 1]))
    with pytest.raises(ValueError, match="'width' must be a positive integer"):
        Camera(True, 24, 30, 30, 16, 12)
