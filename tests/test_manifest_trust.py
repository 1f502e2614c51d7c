"""The manifest as untrusted input (issue 21), through the real command in
subprocesses: a line naming files outside the run never gets them packed; lines
that are not records and a run.json that is not an object are one line, never
a traceback; a file changed after it was written (truncated, emptied) is redone
on resume, to the bytes of a clean run; a manifest from before checksums
resumes by existence, as it did."""
import hashlib
import json
import os
import shutil
import tarfile

import numpy as np
import pytest

from vsao_torch.scenes import pybullet_data_path

from helpers import folder_bytes, manifest_lines, run_vsao

#: The module-scoped fixtures run once: every test of this module on one xdist worker (--dist loadgroup).
pytestmark = pytest.mark.xdist_group("test_manifest_trust")

DUCK = pybullet_data_path("duck.obj")
# tiny and depth-only: these tests are about the bookkeeping, not the AO
TINY = ["--views", "2", "--width", "16", "--height", "12", "--radius", "0.05x", "--up", "z", "--layers", "depth",
        "--formats", "npy,png", "--workers", "0", "--quiet"]


def bake(out, *extra, check=True):
    return run_vsao("bake", DUCK, "--out", out, *TINY, *extra, check=check)


def here(capsys, *args):
    """``vsao ARGS...`` through the command's own ``main`` in this process: (exit code, stderr). The
    same parser, dispatch and error handling as the real command, without a process's ~2 s of imports;
    each behaviour checked this way is also checked through a real subprocess here."""
    from vsao_torch.cli import main

    capsys.readouterr()
    code = main([str(a) for a in args])
    return code, capsys.readouterr().err


@pytest.fixture(scope="module")
def clean(tmp_path_factory):
    """One clean bake with shards: the bytes every redo must give back."""
    out = tmp_path_factory.mktemp("clean") / "o"
    bake(out, "--webdataset")
    return out


def copy_of(clean, tmp_path):
    out = tmp_path / "o"
    shutil.copytree(clean, out)
    return out


def append_lines(out, *lines):
    with open(out / "manifest.jsonl", "a") as f:
        for line in lines:
            f.write((line if isinstance(line, str) else json.dumps(line)) + "\n")


def outputs(out):
    """Every file but the manifest and run.json (the shards included)."""
    return folder_bytes(out, skip=("manifest.jsonl", "run.json"))


def shard_members(out):
    with tarfile.open(out / "webdataset" / "shard-000000.tar") as tar:
        return {m.name: tar.extractfile(m).read() for m in tar.getmembers()}


def test_records_hold_each_files_size_and_sha256(clean):
    recs = manifest_lines(clean)
    assert len(recs) == 2
    for r in recs:
        listed = [p for v in r["files"].values() for p in (v if isinstance(v, list) else [v])]
        assert sorted(r["checksums"]) == sorted(listed)
        for p in listed:
            data = (clean / p).read_bytes()
            assert r["checksums"][p] == {"size": len(data), "sha256": hashlib.sha256(data).hexdigest()}


def test_a_line_naming_files_outside_the_run_is_never_packed(clean, tmp_path):
    out = copy_of(clean, tmp_path)
    secret = tmp_path / "secret.txt"
    secret.write_bytes(b"the secret bytes")
    view0 = next(r for r in manifest_lines(out) if r["view"] == 0)
    hostile = {**view0, "files": {"ao": ["../secret.txt"], "camera": "/etc/hostname"}}
    hostile.pop("checksums")  # as an old record: trusted today on existence alone
    append_lines(out, hostile, {**hostile, "view": 7})  # 7: a view this run does not have
    # and a file of view 1 swapped for a link out of --out (its record untouched)
    cam1 = out / next(r for r in manifest_lines(out) if r["view"] == 1)["files"]["camera"]
    cam1.unlink()
    cam1.symlink_to(secret)
    p = bake(out, "--webdataset")
    members = shard_members(out)
    assert not any(b"the secret bytes" in v for v in members.values())
    assert not any(n.startswith(("../", "/")) for n in members)
    assert secret.read_bytes() == b"the secret bytes" and not cam1.is_symlink()  # replaced, not written through
    # the real views were redone and packed; every member is the file the run wrote
    assert "2 views processed" in p.stderr and "0 already done" in p.stderr
    r0 = next(r for r in reversed(manifest_lines(out)) if r["view"] == 0)
    assert r0["files"] == view0["files"]
    assert outputs(out) == outputs(clean)
    assert members == shard_members(clean)
    # the line for view 7 is left out of the shards and counted, in one line naming the manifest
    said = [line for line in p.stderr.splitlines() if "left out of the WebDataset shards" in line]
    assert len(said) == 1 and "1 view(s)" in said[0] and "manifest.jsonl" in said[0] and "view 7" in said[0]


BAD_LINES = ["123", "[1, 2]", "null", '"text"', "{not json",
             {"mesh": DUCK, "view": 1, "status": "ok", "files": ["duck/0001_ao.npy"]},  # files not an object
             {"mesh": DUCK, "view": 1, "status": "ok", "files": {"ao": 5}},  # a path not a string
             {"mesh": DUCK, "view": "1", "status": "ok", "files": {}},  # view not an integer
             {"mesh": DUCK, "view": 1, "status": "ok", "files": {}, "checksums": []}]


def test_lines_that_are_not_records_are_skipped_and_counted_never_fatal(clean, tmp_path):
    out = copy_of(clean, tmp_path)
    # a valid line that lists no files: not trusted (redone), and no KeyError for the missing AO
    append_lines(out, *BAD_LINES, {"mesh": DUCK, "view": 1, "status": "ok", "files": {}})
    p = bake(out, "--webdataset", check=False)
    assert p.returncode == 0 and "Traceback" not in p.stderr, p.stderr
    said = [line for line in p.stderr.splitlines() if "not manifest records" in line]
    assert len(said) == 1 and f"skipped {len(BAD_LINES)} line(s)" in said[0] and "manifest.jsonl" in said[0]
    assert "1 views processed" in p.stderr and "1 already done" in p.stderr  # view 1 redone, view 0 kept
    assert outputs(out) == outputs(clean)
    assert shard_members(out) == shard_members(clean)


@pytest.mark.parametrize("text", ["[1, 2]", "123", "null"])
def test_a_run_json_that_is_not_an_object_is_one_line(tmp_path, text, capsys):
    out = tmp_path / "o"
    out.mkdir()
    (out / "run.json").write_text(text)
    if text == "null":  # one case through a real process (its exit code and stderr), the others in this one
        p = bake(out, check=False)
        code, err = p.returncode, p.stderr
    else:
        code, err = here(capsys, "bake", DUCK, "--out", out, *TINY)
    assert code == 2 and "Traceback" not in err, err
    assert len(err.strip().splitlines()) == 1
    assert "run.json" in err and "expected a JSON object" in err
    assert sorted(os.listdir(out)) == ["run.json"] and (out / "run.json").read_text() == text  # nothing touched


def test_resume_redoes_a_truncated_or_emptied_file(clean, tmp_path):
    out = copy_of(clean, tmp_path)
    recs = {r["view"]: r for r in manifest_lines(out)}
    ao0 = out / next(p for p in recs[0]["files"]["ao"] if p.endswith(".npy"))
    depth1 = out / next(p for p in recs[1]["files"]["depth"] if p.endswith(".png"))
    ao0.write_bytes(ao0.read_bytes()[: ao0.stat().st_size // 2])
    depth1.write_bytes(b"")
    p = bake(out, "--webdataset")
    assert "2 views processed" in p.stderr and "0 already done" in p.stderr
    assert outputs(out) == outputs(clean)


def test_a_manifest_from_before_checksums_resumes_by_existence(clean, tmp_path):
    """Compatibility, not a fix: an existing dataset's records have no checksums; it resumes as before."""
    out = copy_of(clean, tmp_path)
    old = [{k: v for k, v in r.items() if k != "checksums"} for r in manifest_lines(out)]
    (out / "manifest.jsonl").write_text("".join(json.dumps(r, sort_keys=True) + "\n" for r in old))
    p = bake(out, "--webdataset")
    assert "0 views processed" in p.stderr and "2 already done" in p.stderr
    assert shard_members(out) == shard_members(clean)


def test_vsao_ao_redoes_a_truncated_map(tmp_path, capsys):
    maps = tmp_path / "maps"
    maps.mkdir()
    ys, xs = np.mgrid[0:12, 0:16]
    np.save(maps / "a.npy", (2.0 + 0.05 * xs + 0.02 * ys).astype(np.float32))  # a tilted plane, 2 m away
    out = tmp_path / "o"
    args = ["ao", maps, "--out", out, "--radius", "0.3", "--fx", "20", "--fy", "20", "--cx", "7.5", "--cy", "5.5",
            "--quiet"]
    assert here(capsys, *args)[0] == 0  # the clean run in this process; the resume below is the real command
    clean = folder_bytes(out)
    (rec,) = manifest_lines(out)
    ao = out / rec["files"]["ao"][0]
    ao.write_bytes(ao.read_bytes()[:-10])
    p = run_vsao(*args)
    assert "1 maps processed" in p.stderr and "0 already done" in p.stderr
    assert folder_bytes(out) == clean
    assert rec["checksums"][rec["files"]["ao"][0]]["size"] == ao.stat().st_size
