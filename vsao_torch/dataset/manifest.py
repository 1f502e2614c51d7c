"""A dataset run's bookkeeping in its output folder: ``manifest.jsonl`` (one
line per view, see docs/conventions.md), ``run.json`` (the settings every run
into the folder must share), and the progress and summary of one run.

Why a run survives being killed at any moment (SIGKILL included):

- every image is written to a temporary name and renamed (``io.atomic_path``),
  so a final name only ever holds a whole file;
- a view's manifest line is appended only after its files are in place, in
  one ``write`` on an ``O_APPEND`` descriptor, then flushed to disk; a line
  cut short by a kill is not valid JSON, is ignored when read, and the next
  line starts on a fresh line;
- a view is done only when its last valid line says ``ok``, lists exactly the
  files the run writes for it (relative paths inside the folder) and each
  file still has the size and SHA-256 recorded when it was written
  (``checksums``; a record from before them: the file exists); anything else
  is redone, and redoing is deterministic, so a resumed run ends with the
  bytes an uninterrupted one writes.
- the manifest is read as untrusted input: a line that is not a record as a
  run writes it (not JSON, not an object, fields of the wrong type) is
  skipped, counted in one line on stderr, never trusted and never fatal.
  A resume reads each done file once to check it (SHA-256 runs near disk speed;
  hours of compute are worth the minutes of a large dataset's re-read).

Two runs (``--shard 0/2`` and ``1/2``) can append to one manifest at once:
appends of whole lines with ``O_APPEND`` do not interleave on a local disk.
"""
from __future__ import annotations

import functools
import hashlib
import json
import os
import sys
import time

from ..errors import ArgumentError, one_line, storage_error  # noqa: F401 (one_line: public here before errors.py)
from ..io import atomic_write_text

__all__ = ["Manifest", "RunLog", "MANIFEST", "RUN_FILE", "package_version", "device_kind", "one_line",
           "file_checksums", "safe_relpath"]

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


#: Of each file a record lists, what is recorded when it is written: ``{"size": bytes, "sha256": hex}``.
CHECKSUM = "sha256"
_READ_CHUNK = 1 << 20


def _sha256_file(path) -> tuple[int, str]:
    h, n = hashlib.sha256(), 0
    with open(path, "rb") as f:
        while chunk := f.read(_READ_CHUNK):
            h.update(chunk)
            n += len(chunk)
    return n, h.hexdigest()


def file_checksums(folder, files: dict) -> dict:
    """``{path: {"size": n, "sha256": hex}}`` of every path of ``files`` (by channel, relative to ``folder``).

    Read back once the files are in place, so it is what a resume will read
    (the bytes on disk, not the arrays they came from).
    """
    out = {}
    for p in _flat(files):
        size, digest = _sha256_file(os.path.join(folder, p))
        out[p] = {"size": size, CHECKSUM: digest}
    return out


def _flat(files: dict) -> list[str]:
    out = []
    for v in files.values():
        out += v if isinstance(v, list) else [v]
    return out


def safe_relpath(p) -> bool:
    """Whether ``p`` is a path a run writes: relative, normalised, never leaving the folder (no ``..``)."""
    return (isinstance(p, str) and p != "" and "\0" not in p and not os.path.isabs(p) and os.path.normpath(p) == p
            and ".." not in p.split(os.sep) and p != ".")


def _valid_record(r) -> bool:
    """A record as a run writes it, in the fields a reader relies on (anything else is a bad line)."""
    if not isinstance(r, dict):
        return False
    src = r.get("mesh", r.get("depth"))
    view = r.get("view")
    if not isinstance(src, str) or not isinstance(view, int) or isinstance(view, bool):
        return False
    if not isinstance(r.get("status"), str):
        return False
    files = r.get("files", {})
    if not isinstance(files, dict) or not all(
            isinstance(k, str) and (isinstance(v, str) or (isinstance(v, list) and all(isinstance(x, str) for x in v)))
            for k, v in files.items()):
        return False
    sums = r.get("checksums", {})
    return isinstance(sums, dict) and all(
        isinstance(c, dict) and isinstance(c.get("size"), int) and isinstance(c.get(CHECKSUM), str)
        for c in sums.values())


_REPORTED = set()  # (manifest, bad lines) already said in this process: planning and the shards read it twice


class Manifest:
    """The lines of ``DIR/manifest.jsonl``: read what is done, append what is finished."""

    def __init__(self, folder):
        self.folder = os.fspath(folder)
        self.path = os.path.join(self.folder, MANIFEST)
        #: Lines skipped by the last :meth:`records` (not a record; a last line still being written not counted).
        self.bad_lines = 0
        #: Records :meth:`append` wrote, to say where a run that cannot go on stopped.
        self.appended = 0

    def records(self) -> dict:
        """The last valid record of each (input, view).

        A line that is not a record as a run writes it (cut by a kill, or
        edited: not JSON, not an object, fields of the wrong type) is skipped
        and counted in one line on stderr; it never replaces a valid record.
        """
        out, bad = {}, 0
        try:
            f = open(self.path, "rb")
        except FileNotFoundError:
            return out
        except OSError as e:
            raise ValueError(f"{self.path}: not readable ({e.strerror or e}); expected the manifest of a "
                             f"dataset run (a file of JSON lines)") from None
        with f:
            for line in f:
                try:
                    r = json.loads(line)
                except (ValueError, RecursionError):
                    r = None
                if _valid_record(r):
                    out[_key(r)] = r
                elif line.strip() and line.endswith(b"\n"):  # not the last line, which another run may be writing
                    bad += 1
        self.bad_lines = bad
        if bad and (self.path, bad) not in _REPORTED:
            _REPORTED.add((self.path, bad))
            print(f"vsao: {self.path}: skipped {bad} line(s) that are not manifest records (expected one JSON "
                  f"object per line with mesh or depth, view, status and files as a run writes them); ignored, "
                  f"never trusted", file=sys.stderr)
        return out

    def files(self, record) -> list[str]:
        """Every path a record lists, relative to the folder."""
        return _flat(record.get("files") or {})

    def untrusted(self, record, expected: dict | None = None, hash_files: bool = True) -> str | None:
        """Why an ``ok`` record's files are not to be trusted, or None when they are.

        ``expected``: the files the run writes for that view (by channel); a
        record listing others is not trusted. Each path must be relative and
        inside the folder, a file there (not a link), and, where the record
        has ``checksums``, of the recorded size and SHA-256; a record from
        before checksums only needs its files to exist (old datasets resume as
        they did). ``hash_files=False``: sizes only (a caller hashing the bytes it reads).
        """
        files = record.get("files") or {}
        if expected is not None and files != expected:
            return "its files are not the ones the run writes for this view"
        paths = _flat(files)
        if not paths:
            return "it lists no files"
        sums = record.get("checksums")
        root = os.path.realpath(self.folder)
        for p in paths:
            if not safe_relpath(p):
                return f"{p!r} is not a relative path inside the output folder"
            full = os.path.join(self.folder, p)
            if os.path.islink(full) or not os.path.isfile(full):
                return f"{p} is not a file there"
            if os.path.commonpath([root, os.path.realpath(full)]) != root:  # a linked folder on the way out
                return f"{p} lies outside the output folder"
            if sums is not None:
                c = sums.get(p)
                if c is None:
                    return f"{p} has no checksum"
                try:
                    ok = os.path.getsize(full) == c["size"] and (
                        not hash_files or _sha256_file(full)[1] == c[CHECKSUM])
                except OSError as e:
                    return f"{p} is not readable ({e.strerror or e})"
                if not ok:
                    return f"{p} does not match its recorded size and checksum"
        return None

    def is_done(self, record, expected: dict | None = None) -> bool:
        return record is not None and record.get("status") == "ok" and self.untrusted(record, expected) is None

    def append(self, record: dict) -> None:
        """Append one record as one whole line, flushed to disk.

        A write that fails (a full disk, a file size limit, a read-only
        folder) leaves no part of the line behind and raises a
        :class:`~vsao_torch.errors.StorageError` saying how many records this
        object appended before it: the run cannot go on, and the same command
        resumes from there.
        """
        line = (json.dumps(record, sort_keys=True) + "\n").encode()
        try:
            os.makedirs(self.folder, exist_ok=True)
            fd = os.open(self.path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o666)
        except OSError as e:
            raise self._stopped(e, record) from None
        try:
            size = os.fstat(fd).st_size
            if size:  # a line cut short by a kill: start ours on a line of its own
                with open(self.path, "rb") as f:
                    f.seek(size - 1)
                    if f.read(1) != b"\n":
                        line = b"\n" + line
            done = 0
            try:
                while done < len(line):  # a short write (the disk filling up) is followed by the error
                    done += os.write(fd, line[done:])
                os.fsync(fd)
            except OSError as e:
                self._undo(fd, size, done)
                raise self._stopped(e, record) from None
            self.appended += 1
        finally:
            os.close(fd)

    @staticmethod
    def _undo(fd, size: int, written: int) -> None:
        """Cut a line this process failed to finish, if it is still the file's end (a line another
        run appended after it stays; then the reader skips the piece as a bad line)."""
        try:
            if written and os.fstat(fd).st_size == size + written:
                os.ftruncate(fd, size)
        except OSError:
            pass

    def _stopped(self, e: OSError, record: dict) -> Exception:
        item = f"{record['mesh']} view {record.get('view')}" if "mesh" in record else record.get("depth")
        unit = "view" if "mesh" in record else "map"
        return storage_error(e, path=self.path, stopped=(
            f"the run stopped before recording {item}, after recording {self.appended} {unit}(s) in "
            f"{MANIFEST}; the same command resumes from there"))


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
        if not isinstance(before, dict):
            # refused like other settings, never overwritten: the folder may hold a run we cannot tell apart
            raise ValueError(f"{path}: expected a JSON object of the run's settings, got {type(before).__name__}; "
                             f"move it away to start over, or use another --out folder")
        diff = sorted(k for k in set(before) | set(settings) if before.get(k) != settings.get(k))
        if diff:
            what = "; ".join(f"{k}: {before.get(k)!r} there, {settings.get(k)!r} now" for k in diff)
            raise ArgumentError("out", "{arg} {folder} holds a run with other settings ({what}); use another {arg} "
                                "folder, or the same settings to resume", folder=folder, what=what)
        return
    try:  # the first write of a run: --out a file, below a file, read-only, full
        os.makedirs(folder, exist_ok=True)
        atomic_write_text(path, json.dumps(settings, indent=1, sort_keys=True) + "\n")
    except OSError as e:
        raise storage_error(e, f"--out {folder}", "nothing was written") from None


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
