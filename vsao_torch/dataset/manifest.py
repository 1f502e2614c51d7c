"""A dataset run's bookkeeping in its output folder: ``manifest.jsonl`` (one
line per view, see the conventions), ``run.json`` (the settings every run
into the folder must share), and the progress and summary of one run.

Why a run survives being killed at any moment (SIGKILL included):
- every image is written to a temporary name and renamed (``io.atomic_path``),
  so a final name only ever holds a whole file;
- a view's manifest line is appended only after its files are in place, in
  one ``write`` on an ``O_APPEND`` descriptor, then flushed to disk; a line
  cut short by a kill is not valid JSON, is ignored when read, and the next
  line starts on a fresh line;
- a view is done only when its last line says ``ok`` and its files exist;
  anything else is redone, and redoing is deterministic, so a resumed run
  ends with the bytes an uninterrupted one writes.
Two runs (``--shard 0/2`` and ``1/2``) can append to one manifest at once:
appends of whole lines with ``O_APPEND`` do not interleave on a local disk.
"""
from __future__ import annotations

import functools
import json
import os
import sys
import time

from ..errors import ArgumentError, one_line  # noqa: F401 (one_line: a public name here before errors.py)
from ..io import atomic_write_text

__all__ = ["Manifest", "RunLog", "MANIFEST", "RUN_FILE", "package_version", "device_kind", "one_line"]

MANIFEST = "manifest.jsonl"
RUN_FILE = "run.json"
#: Files of a view that a record lists, by channel (relative to the output folder).
CHANNELS = ("ao", "depth", "normals", "camera")
#: A temporary file older than this is a leftover whoever wrote it (an hour: far above any one file's write).
STALE_TEMP_S = 3600.0


@functools.lru_cache(maxsize=1)
def package_version() -> str:
    """The installed vsao_torch's version, for every record (read from its metadata once)."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("vsao_torch")
    except PackageNotFoundError:
        return "unknown"


def device_kind(device) -> str:
    """``"cuda"`` or ``"cpu"``: what of a run's ``--device`` changes its bytes (not which GPU)."""
    return "cuda" if device and str(device).startswith("cuda") else "cpu"


def _key(record) -> tuple:
    return (record.get("mesh", record.get("depth")), record["view"])


class Manifest:
    """The lines of ``DIR/manifest.jsonl``: read what is done, append what is finished."""

    def __init__(self, folder):
        self.folder = os.fspath(folder)
        self.path = os.path.join(self.folder, MANIFEST)

    def records(self) -> dict:
        """The last record of each (input, view); lines that do not parse (cut by a kill) are skipped."""
        out = {}
        if not os.path.exists(self.path):
            return out
        with open(self.path, "rb") as f:
            for line in f:
                try:
                    r = json.loads(line)
                    out[_key(r)] = r
                except (ValueError, KeyError, TypeError):
                    continue
        return out

    def files(self, record) -> list[str]:
        """Every path a record lists, relative to the folder."""
        out = []
        for v in (record.get("files") or {}).values():
            out += v if isinstance(v, list) else [v]
        return out

    def is_done(self, record) -> bool:
        return (record is not None and record.get("status") == "ok"
                and all(os.path.isfile(os.path.join(self.folder, p)) for p in self.files(record)))

    def append(self, record: dict) -> None:
        line = (json.dumps(record, sort_keys=True) + "\n").encode()
        os.makedirs(self.folder, exist_ok=True)
        fd = os.open(self.path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o666)
        try:
            size = os.fstat(fd).st_size
            if size:  # a line cut short by a kill: start ours on a line of its own
                with open(self.path, "rb") as f:
                    f.seek(size - 1)
                    if f.read(1) != b"\n":
                        line = b"\n" + line
            os.write(fd, line)
            os.fsync(fd)
        finally:
            os.close(fd)


def check_run_settings(folder, settings: dict) -> None:
    """Record the run's settings in ``DIR/run.json``, or refuse a folder made with other settings.

    Without this a second command with another radius would skip every view
    the first one finished and mix two datasets in one folder.
    """
    path = os.path.join(folder, RUN_FILE)
    settings = json.loads(json.dumps(settings))  # tuples -> lists, as they read back
    if os.path.exists(path):
        try:
            before = json.load(open(path))
        except (OSError, ValueError) as e:
            raise ValueError(f"{path}: not readable JSON ({e}); move it away to start over") from None
        diff = sorted(k for k in set(before) | set(settings) if before.get(k) != settings.get(k))
        if diff:
            what = "; ".join(f"{k}: {before.get(k)!r} there, {settings.get(k)!r} now" for k in diff)
            raise ArgumentError("out", "{arg} {folder} holds a run with other settings ({what}); use another {arg} "
                                "folder, or the same settings to resume", folder=folder, what=what)
        return
    os.makedirs(folder, exist_ok=True)
    atomic_write_text(path, json.dumps(settings, indent=1, sort_keys=True) + "\n")


def sweep_temporaries(folder, wait_s: float = 0.0) -> int:
    """Delete temporary files (``.tmp-<host>-<pid>-...``, see ``io.temp_prefix``) left by killed writers.

    A file is a leftover when its writer ran on this host and its process is
    gone, or when it is older than :data:`STALE_TEMP_S` (a writer on another
    host sharing the folder: a live one keeps a temporary file for the
    seconds one file takes to write).

    With ``wait_s``, this host's files whose writer is alive are watched for
    up to ``wait_s`` seconds: each is renamed by its writer (a live write
    ending) or deleted once its writer is gone. The Ray engine needs it: a
    killed driver's Ray workers outlive it until Ray notices (a fraction of
    a second), and one caught mid-write left its file after a single look
    (issue 21). A live writer's file is never deleted.
    """
    import socket

    host = socket.gethostname().replace("-", "_")
    now, n, watched = time.time(), 0, []
    for root, _, files in os.walk(folder):
        for f in files:
            if not f.startswith(".tmp-"):
                continue
            parts = f.split("-")
            path = os.path.join(root, f)
            mine = len(parts) > 3 and parts[1] == host and parts[2].isdigit()
            try:
                stale = now - os.stat(path).st_mtime > STALE_TEMP_S
            except FileNotFoundError:
                continue
            if not stale and (not mine or _alive(int(parts[2]))):
                if mine:
                    watched.append((path, int(parts[2])))
                continue  # a live writer (another shard) may still be using it
            n += _unlink(path)
    deadline = time.monotonic() + wait_s
    while watched and time.monotonic() < deadline:
        time.sleep(0.05)
        still = []
        for path, pid in watched:
            if not os.path.exists(path):
                continue  # renamed: the write finished
            if _alive(pid):
                still.append((path, pid))
            else:
                n += _unlink(path)
        watched = still
    return n


def _unlink(path) -> int:
    try:
        os.unlink(path)
        return 1
    except FileNotFoundError:
        return 0


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    try:  # a zombie (killed, not yet reaped by its parent) answers the signal but never writes again
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rpartition(")")[2].split()[0] != "Z"
    except (OSError, IndexError):
        return True


class RunLog:
    """One run's progress bar, failure lines and summary.

    Args:
        command: ``"bake"`` or ``"ao"``, for messages.
        total: views this run will process (those not already done).
        skipped: views found done.
        progress: draw a tqdm bar (views/s and ETA) on stderr.
        unit: what one item is called in messages ("view", "map").
    """

    def __init__(self, command: str, total: int, skipped: int, progress: bool = True, unit: str = "view"):
        self.command, self.total, self.skipped, self.unit = command, total, skipped, unit
        self.ok, self.failed, self.t0 = 0, [], time.perf_counter()
        self.stages = {}
        self.bar = None
        if progress and total:
            from tqdm import tqdm

            self.bar = tqdm(total=total, desc=f"vsao {command}", unit=unit, file=sys.stderr, dynamic_ncols=True)

    def add_time(self, stage: str, seconds: float) -> None:
        self.stages[stage] = self.stages.get(stage, 0.0) + seconds

    def done(self, record: dict) -> None:
        if record["status"] == "ok":
            self.ok += 1
        else:
            self.failed.append(record)
            msg = f"vsao {self.command}: failed: {record['error']}"
            (self.bar.write(msg, file=sys.stderr) if self.bar else print(msg, file=sys.stderr))
        if self.bar:
            self.bar.update(1)

    def finish(self) -> dict:
        """Close the bar, print the summary (stderr); returns it as a dict."""
        if self.bar:
            self.bar.close()
        wall = time.perf_counter() - self.t0
        n = self.ok + len(self.failed)
        summary = {"ok": self.ok, "failed": len(self.failed), "skipped": self.skipped, "seconds": wall,
                   "views_per_s": n / wall if wall > 0 and n else 0.0, "stages_s": dict(self.stages)}
        u = self.unit
        line = (f"vsao {self.command}: {n} {u}s processed in {wall:.1f} s ({summary['views_per_s']:.2f} {u}s/s): "
                f"{self.ok} ok, {len(self.failed)} failed; {self.skipped} already done")
        if self.stages:
            line += "; time in " + ", ".join(f"{k} {v:.1f} s" for k, v in self.stages.items())
        print(line, file=sys.stderr)
        for r in self.failed[:20]:
            print(f"  failed: {r['error']}", file=sys.stderr)
        if len(self.failed) > 20:
            print(f"  ... and {len(self.failed) - 20} more (see the manifest)", file=sys.stderr)
        return summary
