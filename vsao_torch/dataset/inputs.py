"""A run's inputs: files, folders (searched recursively) and glob patterns,
expanded once, in a fixed order, each with the name its outputs go under.

A name is the input's path relative to where it was found (the folder
given, or the fixed part of a glob), without its suffix: ``data/a/duck.obj``
found under ``data/`` is ``a/duck``. The same command always gives the same
names, which is what resuming relies on. Names never collide and never leave
the output folder (issue 21):

- two inputs that would share a name and differ in suffix (``duck.obj`` and
  ``duck.stl``) keep their suffixes (``duck-obj``), as before;
- two that would share a name and a suffix (``a/duck.obj`` and
  ``b/duck.obj`` given as files or as two folders) are named by their path
  relative to the deepest folder holding all of them (``a/duck``,
  ``b/duck``); a name still taken gets ``~2``, ``~3``, ... in sorted order;
- a name that would climb out of its base (a glob through ``..``,
  ``in/*/../../good/box.obj``) is the path relative to the deepest folder
  holding both the input and its base (``good/box``);
- inputs that are one file (a symlink, a path through ``..`` or a symlinked
  folder) are one input, under a path that is no symlink, the shortest.

Inputs that no rule touches keep exactly the names earlier versions gave
them, so existing output folders resume. Every rename is told on stderr.
Globs are expanded here, not by :mod:`glob`: ``**`` lists each real folder
once, so a symlink is followed at most once and a loop (``self -> .``,
``up -> ..``) ends.
"""
from __future__ import annotations

import fnmatch
import os
import sys

__all__ = ["expand_inputs", "select_shard", "parse_shard", "glob_once"]

_GLOB_CHARS = set("*?[")


def _fixed_prefix(pattern: str) -> str:
    parts = []
    for part in pattern.split(os.sep):
        if _GLOB_CHARS & set(part):
            break
        parts.append(part)
    return os.sep.join(parts) or "."


def _dir_key(path):
    try:
        st = os.stat(path)
    except OSError:
        return None
    return (st.st_dev, st.st_ino)


def _folders_once(top: str, seen: set) -> list[str]:
    """``top`` and the folders below it (hidden ones left out, as :mod:`glob` does), each real folder
    once across ``seen``: real subfolders before symlinked ones, so a folder reached both ways is
    listed under its own path, and a symlink back up the tree finds its target seen and stops."""
    found, queue, links = [], [top], []
    while queue or links:
        d = queue.pop(0) if queue else links.pop(0)
        key = _dir_key(d or ".")
        if key is None or key in seen:
            continue
        seen.add(key)
        found.append(d)
        try:
            entries = sorted(os.scandir(d or "."), key=lambda e: e.name)
        except OSError:  # unreadable: nothing below it is an input
            continue
        for e in entries:
            try:
                if e.name.startswith(".") or not e.is_dir():
                    continue
                (links if e.is_symlink() else queue).append(os.path.join(d, e.name))
            except OSError:
                continue
    return found


def glob_once(pattern: str) -> list[str]:
    """Paths matching ``pattern`` (``*``, ``?``, ``[...]``, and ``**`` for any folders, as
    ``glob.glob(recursive=True)``), with each real folder searched once per ``**``: a symlink loop ends."""
    parts = pattern.split(os.sep)
    paths = [os.sep] if pattern.startswith(os.sep) else [""]
    if pattern.startswith(os.sep):
        parts = parts[1:]
    for i, part in enumerate(parts):
        last = i == len(parts) - 1
        nxt = []
        if part == "**":
            seen = set()
            for p in paths:
                for d in _folders_once(p, seen):
                    nxt.append(d)
                    if last:  # a final ** matches files too
                        try:
                            nxt += [os.path.join(d, f) for f in sorted(os.listdir(d or "."))
                                    if not f.startswith(".") and not os.path.isdir(os.path.join(d, f))]
                        except OSError:
                            pass
        elif _GLOB_CHARS & set(part):
            for p in paths:
                try:
                    names = sorted(os.listdir(p or "."))
                except OSError:
                    continue
                if not part.startswith("."):
                    names = [n for n in names if not n.startswith(".")]
                nxt += [os.path.join(p, n) for n in fnmatch.filter(names, part)]
        else:
            nxt = [os.path.join(p, part) if part else p for p in paths]
        if not last:
            nxt = [p for p in nxt if os.path.isdir(p or ".")]
        paths = list(dict.fromkeys(nxt))
    return [p for p in paths if p and os.path.lexists(p)]


def _climbs(name: str) -> bool:
    return os.path.isabs(name) or any(c in ("", ".", "..") for c in name.split(os.sep))


def _tell(what, path, name, why):
    print(f"{what} {path}: written as {name.replace(os.sep, '/')} ({why})", file=sys.stderr)


def _listed(name: str, extensions, pattern, exclude) -> bool:
    """Whether a folder or a glob takes the file ``name``: its suffix, then ``pattern`` (None: any
    name) and none of ``exclude`` (fnmatch on the file name)."""
    return (os.path.splitext(name)[1].lower() in extensions
            and (pattern is None or fnmatch.fnmatch(name, pattern))
            and not any(fnmatch.fnmatch(name, x) for x in exclude))


def _kinds(extensions, pattern, exclude) -> str:
    """What a folder or a glob takes, for an error: "file ending in .npy, .png matching '*_depth.*'"."""
    text = f"file ending in {', '.join(sorted(extensions))}"
    if pattern is not None:
        text += f" matching {pattern!r}"
    if exclude:
        text += f" but {' '.join(exclude)}"
    return text


def expand_inputs(inputs, extensions, what: str = "input", pattern: str | None = None,
                  exclude=()) -> list[tuple[str, str]]:
    """(path, name) of every input file, sorted by path, without duplicates (one file reached by
    several paths is one input), with names that never collide nor leave the output folder.

    Args:
        inputs: paths of files or folders, or glob patterns (``**`` recursive).
        extensions: suffixes (lower case, with the dot) a folder or a glob
            picks up; a file named explicitly is taken whatever its suffix.
        what: the word for an input in errors ("mesh", "depth map").
        pattern, exclude: of those, a folder or a glob takes only files whose
            name matches ``pattern`` (fnmatch; None: any) and none of the
            ``exclude`` patterns; a file named explicitly is taken as given.

    Raises:
        FileNotFoundError: an input that is no file, no folder and matches nothing.
        ValueError: no input at all.
    """
    found = {}  # path -> base folder
    for item in inputs:
        item = os.fspath(item)
        if _GLOB_CHARS & set(item):
            matches = [m for m in glob_once(item)
                       if os.path.isfile(m) and _listed(os.path.basename(m), extensions, pattern, exclude)]
            if not matches:
                raise FileNotFoundError(f"{what} pattern {item!r} matches no {_kinds(extensions, pattern, exclude)}")
            for m in matches:
                found.setdefault(os.path.normpath(m), _fixed_prefix(item))
        elif os.path.isdir(item):
            n = 0
            for root, dirs, files in os.walk(item):
                dirs.sort()
                for f in files:
                    if not f.startswith(".") and _listed(f, extensions, pattern, exclude):
                        found.setdefault(os.path.normpath(os.path.join(root, f)), item)
                        n += 1
            if not n:
                raise FileNotFoundError(f"{what} folder {item} holds no {_kinds(extensions, pattern, exclude)}")
        elif os.path.isfile(item):
            found.setdefault(os.path.normpath(item), os.path.dirname(item) or ".")
        else:
            raise FileNotFoundError(f"{what} {item}: no such file or folder")
    if not found:
        raise ValueError(f"no {what} given")
    # one file reached by several paths (a symlink, a symlinked folder, a path through ..) is done
    # once, under a path that is no symlink, the shortest of those: the one a run without the alias used
    by_real = {}
    for p in found:
        by_real.setdefault(os.path.realpath(p), []).append(p)
    first = (min(ps, key=lambda p: (os.path.islink(p), p.count(os.sep), p)) for ps in by_real.values())
    found = {p: found[p] for p in first}
    names = {}
    for p, base in found.items():
        n = os.path.splitext(os.path.relpath(p, base))[0]
        if _climbs(n):  # a glob through ..: name it from the deepest folder holding it and its base
            root = os.path.commonpath([os.path.abspath(p), os.path.abspath(base)])
            n = os.path.splitext(os.path.relpath(os.path.abspath(p), root))[0]
            _tell(what, p, n, f"its path from {base} leaves the output folder")
        names[p] = n
    clash = {}
    for p, n in names.items():
        clash.setdefault(n, []).append(p)
    fixed = {n for n, ps in clash.items() if len(ps) == 1}  # today's names, kept: old folders resume
    renamed = {}
    for n, paths in clash.items():
        if len(paths) == 1:
            continue
        suffixes = [os.path.splitext(p)[1].lower() for p in paths]
        if len(set(suffixes)) == len(paths):  # duck.obj, duck.stl: the names earlier versions gave
            renamed.update({p: (n + "-" + s.lstrip("."), None) for p, s in zip(paths, suffixes)})
            continue
        # the same name and suffix from different folders: the paths below the deepest common folder
        root = os.path.commonpath([os.path.abspath(p) for p in paths])
        rel = {p: os.path.relpath(os.path.abspath(p), root) for p in paths}
        stems = {p: os.path.splitext(r)[0] for p, r in rel.items()}
        if len(set(stems.values())) < len(paths):  # a/duck.obj, a/duck.OBJ, b/duck.obj
            stems = {p: s + "-" + os.path.splitext(p)[1].lstrip(".").lower() for p, s in stems.items()}
        others = ", ".join(sorted(paths))
        renamed.update({p: (s, f"{others} would all be {n.replace(os.sep, '/')}") for p, s in stems.items()})
    taken = set(fixed)
    for p in sorted(renamed):  # sorted: the same inputs always give the same names
        n, why = renamed[p]
        final, k = n, 2
        while final in taken:
            final, k = f"{n}~{k}", k + 1
        taken.add(final)
        names[p] = final
        if why or final != n:
            _tell(what, p, final, why or f"{n.replace(os.sep, '/')} is another input's name")
    return [(p, names[p].replace(os.sep, "/")) for p in sorted(found)]


def parse_shard(text) -> tuple[int, int]:
    """``"I/N"`` -> (I, N) with 0 <= I < N."""
    try:
        i, n = (int(v) for v in str(text).split("/"))
    except ValueError:
        raise ValueError(f"--shard {text!r}: expected I/N, e.g. 0/4 (inputs I, I+N, I+2N, ... of the sorted list)") from None
    if not (n >= 1 and 0 <= i < n):
        raise ValueError(f"--shard {text!r}: expected 0 <= I < N")
    return i, n


def select_shard(items: list, shard: tuple[int, int]) -> list:
    """Every N-th item from the I-th: shards of one sorted list share nothing and cover it."""
    i, n = shard
    return items[i::n]
