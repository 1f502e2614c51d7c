"""A run's inputs: files, folders (searched recursively) and glob patterns,
expanded once, in a fixed order, each with the name its outputs go under.

A name is the input's path relative to where it was found (the folder
given, or the fixed part of a glob), without its suffix: ``data/a/duck.obj``
found under ``data/`` is ``a/duck``. Two inputs that would share a name
(``duck.obj`` and ``duck.stl``) keep their suffixes (``duck-obj``). The same
command always gives the same names, which is what resuming relies on.
"""
from __future__ import annotations

import glob
import os

__all__ = ["expand_inputs", "select_shard", "parse_shard"]

_GLOB_CHARS = set("*?[")


def _fixed_prefix(pattern: str) -> str:
    parts = []
    for part in pattern.split(os.sep):
        if _GLOB_CHARS & set(part):
            break
        parts.append(part)
    return os.sep.join(parts) or "."


def expand_inputs(inputs, extensions, what: str = "input") -> list[tuple[str, str]]:
    """(path, name) of every input file, sorted by path, without duplicates.

    Args:
        inputs: paths of files or folders, or glob patterns (``**`` recursive).
        extensions: suffixes (lower case, with the dot) a folder or a glob
            picks up; a file named explicitly is taken whatever its suffix.
        what: the word for an input in errors ("mesh", "depth map").

    Raises:
        FileNotFoundError: an input that is no file, no folder and matches nothing.
        ValueError: no input at all.
    """
    found = {}  # path -> (base folder, explicit)
    for item in inputs:
        item = os.fspath(item)
        if _GLOB_CHARS & set(item):
            matches = [m for m in glob.glob(item, recursive=True)
                       if os.path.isfile(m) and os.path.splitext(m)[1].lower() in extensions]
            if not matches:
                raise FileNotFoundError(f"{what} pattern {item!r} matches no file ending in {', '.join(sorted(extensions))}")
            for m in matches:
                found.setdefault(os.path.normpath(m), _fixed_prefix(item))
        elif os.path.isdir(item):
            n = 0
            for root, dirs, files in os.walk(item):
                dirs.sort()
                for f in files:
                    if os.path.splitext(f)[1].lower() in extensions and not f.startswith("."):
                        found.setdefault(os.path.normpath(os.path.join(root, f)), item)
                        n += 1
            if not n:
                raise FileNotFoundError(f"{what} folder {item} holds no file ending in {', '.join(sorted(extensions))}")
        elif os.path.isfile(item):
            found.setdefault(os.path.normpath(item), os.path.dirname(item) or ".")
        else:
            raise FileNotFoundError(f"{what} {item}: no such file or folder")
    if not found:
        raise ValueError(f"no {what} given")
    names = {p: os.path.splitext(os.path.relpath(p, base))[0] for p, base in found.items()}
    clash = {}
    for p, n in names.items():
        clash.setdefault(n, []).append(p)
    for n, paths in clash.items():
        if len(paths) > 1:
            for p in paths:
                names[p] = n + "-" + os.path.splitext(p)[1].lstrip(".").lower()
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
