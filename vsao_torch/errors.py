"""What the package's error messages share: an exception as one line, and an
error that names the argument it refuses, so that the ``vsao`` command can
name its flag (``--radius``) where the library names the argument (``radius``).
"""
from __future__ import annotations

__all__ = ["one_line", "ArgumentError", "ArgumentPathError"]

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
