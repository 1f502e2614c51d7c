"""WebDataset tar shards of a dataset folder's done views: the format
training pipelines stream (``webdataset.WebDataset("DIR/webdataset/*.tar")``).

A sample is one view: key ``<name>/<view>``, members ``<key>.ao.<ext>``,
``<key>.depth.<ext>``, ``<key>.normals.<ext>``, ``<key>.camera.json`` and
``<key>.meta.json`` (mesh, view, method, settings, radius). Shards are
rebuilt from the manifest at the end of each run, with fixed member
metadata (:data:`MEMBER_FIELDS`: mtime 0, owner 0, mode 0644), so the same views give the same
bytes; each shard is written to a temporary name and renamed.

A shard packs only what the run wrote (issue 21: an appended manifest line
could name any file, and it was packed): a view's record must list exactly
the files the run writes for it (``expected``), as relative paths inside the
folder, each a file there whose bytes match the size and SHA-256 recorded
when it was written (a record from before checksums: the file exists). The
bytes checked are the bytes packed. A view that fails is left out and
counted in one line on stderr.
"""
from __future__ import annotations

import io
import json
import hashlib
import os
import sys
import tarfile

from ..errors import storage_error
from ..io import atomic_path
from .manifest import CHECKSUM, Manifest

__all__ = ["write_shards", "SHARD_DIR", "SAMPLES_PER_SHARD"]

SHARD_DIR = "webdataset"
#: Views per tar: a 512x512 view in npy is about 5 MB (AO 1, depth 1, normals 3), so 256 views make
#: shards of about 1 GB at most, in the range streaming readers are tuned for (hundreds of MB).
SAMPLES_PER_SHARD = 256


#: Every member's metadata, fixed, so the same views give the same bytes.
MEMBER_FIELDS = {"mtime": 0, "mode": 0o644, "uid": 0, "gid": 0}


def _member(tar, name, data: bytes):
    info = tarfile.TarInfo(name)
    info.size = len(data)
    for k, v in MEMBER_FIELDS.items():
        setattr(info, k, v)
    tar.addfile(info, io.BytesIO(data))


def _view_bytes(m: Manifest, r: dict) -> tuple[list[tuple[str, str, bytes]] | None, str]:
    """[(channel, path, bytes)] of a view's files, each checked against its record; or (None, why not)."""
    why = m.untrusted(r, hash_files=False)  # paths relative and inside, files (not links) there; hashed below
    if why:
        return None, why
    if any("." not in os.path.basename(p) for p in m.files(r)):
        return None, "a file without a suffix"
    ao = r["files"].get("ao")
    if not (isinstance(ao, list) and ao and "_ao." in ao[0]):
        return None, "it lists no AO file"
    sums = r.get("checksums")
    out = []
    for channel, paths in r["files"].items():
        for p in paths if isinstance(paths, list) else [paths]:
            try:
                with open(os.path.join(m.folder, p), "rb") as f:
                    data = f.read()
            except OSError as e:
                return None, f"{p} is not readable ({e.strerror or e})"
            if sums is not None and (len(data) != sums[p]["size"]
                                     or hashlib.sha256(data).hexdigest() != sums[p][CHECKSUM]):
                return None, f"{p} does not match its recorded size and checksum"
            out.append((channel, p, data))
    return out, ""


def write_shards(out, inputs: set | None = None, prefix: str = "shard", samples_per_shard: int = SAMPLES_PER_SHARD,
                 expected: dict | None = None) -> list[str]:
    """Write ``out/webdataset/<prefix>-NNNNNN.tar`` from the done views of ``out``'s manifest.

    Args:
        inputs: only views of these input paths (one ``--shard``'s meshes); None: all.
        expected: (input path, view) -> the files by channel the run writes for that view; a
            record of one of ``inputs`` that is not a key here, or lists other files, is left out
            (and counted). None: any record whose files pass the checks of the module doc.
    Returns:
        The shard paths written, relative to ``out``.
    """
    m = Manifest(out)
    recs, refused = [], []
    for key, r in m.records().items():
        if r.get("status") != "ok" or (inputs is not None and key[0] not in inputs):
            continue
        if expected is not None and expected.get(key) != r.get("files"):
            refused.append((key, "its files are not the ones the run writes for this view"))
            continue
        recs.append(r)
    recs.sort(key=lambda r: (r.get("mesh", r.get("depth")), r["view"]))
    written, batch = [], []

    def flush():  # one shard of whole, checked views, read one shard at a time
        rel = f"{SHARD_DIR}/{prefix}-{len(written):06d}.tar"
        with atomic_path(os.path.join(out, rel)) as tmp, tarfile.open(tmp, "w", format=tarfile.GNU_FORMAT) as tar:
            for r, data in batch:
                ao_path = r["files"]["ao"][0]
                key = ao_path[: ao_path.rindex("_ao.")]
                for channel, p, blob in data:
                    _member(tar, f"{key}.{channel}.{p.rsplit('.', 1)[1]}", blob)
                meta = {k2: r.get(k2) for k2 in ("mesh", "depth", "view", "method", "settings", "radius")
                        if k2 in r}
                _member(tar, f"{key}.meta.json", json.dumps(meta, sort_keys=True).encode())
        written.append(rel)
        batch.clear()

    try:
        for r in recs:
            data, why = _view_bytes(m, r)
            if data is None:
                refused.append((_key(r), why))
                continue
            batch.append((r, data))
            if len(batch) == samples_per_shard:
                flush()
        if batch:
            flush()
    except OSError as e:  # a full disk, a read-only folder: the views are safe, only the shards are not complete
        raise storage_error(e, stopped=(
            f"{len(written)} WebDataset shard(s) written of about {-(-len(recs) // samples_per_shard)}; every view "
            f"done so far is recorded in {m.path}; the same command writes the shards again")) from None
    if refused:
        (src, view), why = refused[0]
        print(f"vsao: {m.path}: {len(refused)} view(s) left out of the WebDataset shards, their records not "
              f"trusted (expected the files the run wrote for the view, inside {out}, matching their checksums); "
              f"first: {src} view {view}: {why}", file=sys.stderr)
    return written


def _key(r) -> tuple:
    return (r.get("mesh", r.get("depth")), r["view"])
