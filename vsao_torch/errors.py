"""What the package's error messages share: an exception as one line, and an
error that names the argument it refuses, so that the ``vsao`` command can
name its flag (``--radius``) where the library names the argument (``radius``).
"""
from __future__ import annotations

import errno
import os

__all__ = ["one_line", "ArgumentError", "ArgumentPathError", "StorageError", "storage_error"]

#: Of a library's own message (quoted inside ours), the characters kept: enough to say what went wrong.
MAX_QUOTED = 300

# glGetError codes by name; PyOpenGL's GLError often carries no description
_GL_ERRORS = {0x0500: "GL_INVALID_ENUM", 0x0501: "GL_INVALID_VALUE", 0x0502: "GL_INVALID_OPERATION",
              0x0505: "GL_OUT_OF_MEMORY", 0x0506: "GL_INVALID_FRAMEBUFFER_OPERATION"}


def one_line(e: BaseException, typed: bool = False) -> str:
    """An exception's message on one line, or its type's name when it has none.

    Args:
        typed: for another library's exception quoted inside one of ours: the
            type's name first (it often says more than the message) and at
            most :data:`MAX_QUOTED` characters of the message. Without it, the
            whole message (ours, which names the file and the reason: a
            manifest's ``error``).

    PyOpenGL's GLError prints every argument of the failed call over many
    lines; it is named by the call and the GL error instead.
    """
    if hasattr(e, "baseOperation") and hasattr(e, "err"):  # OpenGL.error.GLError
        op = getattr(e.baseOperation, "__name__", e.baseOperation)
        return f"{op} failed with {_GL_ERRORS.get(e.err, f'GL error {e.err}')}"
    text = " ".join(str(e).split())
    if not text:
        return type(e).__name__
    return f"{type(e).__name__}: {text[:MAX_QUOTED]}" if typed else text


class ArgumentError(ValueError):
    """A bad argument, its message written once for every spelling of the argument's name.

    Args:
        argument: the name as the library spells it (``radius``, ``depth_scale``).
        template: the message, with ``{arg}`` wherever the name goes; other
            fields are filled from ``values`` (so braces in a value stay as they are).

    ``str(e)`` names the argument; :meth:`naming` gives the message with
    another name in its place (the command's flag).
    """

    def __init__(self, argument: str, template: str, **values):
        self.argument, self.template, self.values = argument, template, values
        super().__init__(self.naming(argument))

    def naming(self, name: str) -> str:
        """The message with ``name`` where the argument's name goes."""
        return self.template.format(arg=name, **self.values)

    def __reduce__(self):  # the default pickles str(e) as the only argument
        return _rebuild, (type(self), self.argument, self.template, self.values)


class ArgumentPathError(ArgumentError, FileNotFoundError):
    """An argument naming a file or folder that is not there."""


def _rebuild(cls, argument, template, values):
    return cls(argument, template, **values)


# What a filesystem failure means and what to do about it, by errno (issue 21: one line, never a traceback)
_FULL = "free space (or give another path) and run again"
_IN_THE_WAY = "move it away or give another path"
_STORAGE = {
    errno.ENOSPC: ("the disk is full", _FULL),
    errno.EDQUOT: ("the disk quota is used up", _FULL),
    errno.EFBIG: ("a file size limit was reached: ulimit -f, or the filesystem's largest file",
                  "raise the limit (or give another path) and run again"),
    errno.EROFS: ("a read-only filesystem", "give a path on a writable one"),
    errno.EACCES: ("no permission to write there", "make it writable or give another path"),
    errno.EPERM: ("no permission to write there", "make it writable or give another path"),
    errno.ENOTDIR: ("a file on this path where a folder is needed", _IN_THE_WAY),
    errno.EEXIST: ("a file where a folder is needed", _IN_THE_WAY),
    errno.EISDIR: ("a folder where a file is needed", "give a file's path"),
}


class StorageError(OSError):
    """A filesystem failure (full, read-only, a file where a folder should be) as one line that
    names the path and what to do; ``errno`` is the failure's. Made by :func:`storage_error`."""

    def __init__(self, code, message: str, path=None):
        super().__init__(code, message)
        self.filename = path

    def __str__(self):
        return self.strerror

    def __reduce__(self):  # OSError pickles (errno, strerror) only
        return type(self), (self.errno, self.strerror, self.filename)


def storage_error(e: OSError, where: str | None = None, stopped: str | None = None, path=None) -> StorageError:
    """``e`` as one :class:`StorageError` line: ``[where: ]path: reason (what it means): what to do[; stopped]``.

    Args:
        where: what was being written, as the user named it (``--out o``); the path is left
            out when ``where`` already ends with it.
        stopped: for a run that cannot go on, where it stopped (what is done and recorded).
        path: the path, when ``e`` names none (a failed ``write`` on a descriptor).
    A :class:`StorageError` already made is returned as it is.
    """
    if isinstance(e, StorageError):
        return e
    path = path if path is not None else (e.filename2 or e.filename)
    path = None if path is None else os.fspath(path)
    reason, todo = _STORAGE.get(e.errno, (None, "check the path and run again"))
    what = e.strerror or one_line(e, typed=True)
    if path is None or (where and (where == path or where.endswith(" " + path))):
        head = where or "writing failed"
    else:
        head = f"{where}: {path}" if where else path
    line = f"{head}: {what}" + (f" ({reason})" if reason else "") + f": {todo}"
    return StorageError(e.errno, line + (f"; {stopped}" if stopped else ""), path)
