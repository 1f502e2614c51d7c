"""WebDataset tar shards of a dataset folder's done views: the format
training pipelines stream (``webdataset.WebDataset("DIR/webdataset/*.tar")``).

A sample is one view: key ``<name>/<view>``, members ``<key>.ao.<ext>``,
``<key>.depth.<ext>``, ``<key>.normals.<ext>``, ``<key>.camera.json`` and
``<key>.meta.json`` (mesh, view, method, settings, radius). Shards are
rebuilt from the manifest at the end of each run, with fixed member
metadata (:data:`MEMBER_FIELDS`: mtime 0, owner 0, mode 0644), so the same views give the same
bytes; each shard is written to a temporary name and renamed.
"""
from __future__ import annotations

import io
import json
import os
import tarfile

from ..io import atomic_path
from .manifest import Manifest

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


def write_shards(out, inputs: set | None = None, prefix: str = "shard", samples_per_shard: int = SAMPLES_PER_SHARD) -> list[str]:
    """Write ``out/webdataset/<prefix>-NNNNNN.tar`` from the done views of ``out``'s manifest.

    Args:
        inputs: only views of these input paths (one ``--shard``'s meshes); None: all.
    Returns:
        The shard paths written, relative to ``out``.
    """
    m = Manifest(out)
    recs = [r for r in m.records().values() if m.is_done(r) and (inputs is None or r.get("mesh", r.get("depth")) in inputs)]
    recs.sort(key=lambda r: (r.get("mesh", r.get("depth")), r["view"]))
    written = []
    for k in range(0, len(recs), samples_per_shard):
        rel = f"{SHARD_DIR}/{prefix}-{k // samples_per_shard:06d}.tar"
        with atomic_path(os.path.join(out, rel)) as tmp, tarfile.open(tmp, "w", format=tarfile.GNU_FORMAT) as tar:
            for r in recs[k:k + samples_per_shard]:
                ao_path = r["files"]["ao"][0]
                key = ao_path[: ao_path.rindex("_ao.")]
                for channel, paths in r["files"].items():
                    for p in paths if isinstance(paths, list) else [paths]:
                        ext = p.rsplit(".", 1)[1]
                        with open(os.path.join(out, p), "rb") as f:
                            _member(tar, f"{key}.{channel}.{ext}", f.read())
                meta = {k2: r.get(k2) for k2 in ("mesh", "depth", "view", "method", "settings", "radius")
                        if k2 in r}
                _member(tar, f"{key}.meta.json", json.dumps(meta, sort_keys=True).encode())
        written.append(rel)
    return written
