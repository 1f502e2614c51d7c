"""The shared error pieces: one_line (every module's one way to put an exception
on one line) and ArgumentError (a library error naming its argument, which the
CLI names by its flag)."""
import pickle

import pytest

from vsao_torch.errors import MAX_QUOTED, ArgumentError, ArgumentPathError, one_line


def test_one_line_joins_the_message_and_names_a_silent_exception_by_type():
    assert one_line(ValueError("mesh file a.obj:\n  no   triangles")) == "mesh file a.obj: no triangles"
    assert one_line(RuntimeError()) == "RuntimeError"
    assert one_line(RuntimeError(), typed=True) == "RuntimeError"


def test_one_line_typed_quotes_another_library_briefly():
    long = OSError("x" * 1000 + "\nend")
    text = one_line(long, typed=True)
    assert text == "OSError: " + "x" * MAX_QUOTED
    assert one_line(long).endswith(" end")  # ours are kept whole


def test_one_line_names_a_gl_error_by_its_call():
    class GLError(Exception):  # the two attributes PyOpenGL's GLError carries, and its many-line str
        baseOperation = type("glRenderbufferStorage", (), {})
        err = 0x0505

        def __str__(self):
            return "GLError(\n err = 1285,\n baseOperation = glRenderbufferStorage,\n cArguments = (...)\n)"

    assert one_line(GLError(), typed=True) == "glRenderbufferStorage failed with GL_OUT_OF_MEMORY"


def test_argument_error_names_the_argument_and_renames_it_everywhere():
    e = ArgumentError("depth_scale", "{arg} {value!r}: must be > 0; give {arg} as a number", value="{0}")
    assert isinstance(e, ValueError) and e.argument == "depth_scale"
    assert str(e) == "depth_scale '{0}': must be > 0; give depth_scale as a number"  # braces in a value stay
    assert e.naming("--depth-scale") == "--depth-scale '{0}': must be > 0; give --depth-scale as a number"
    back = pickle.loads(pickle.dumps(e))
    assert type(back) is ArgumentError and back.naming("--x") == e.naming("--x")
    with pytest.raises(FileNotFoundError, match="^normals nd: no such folder$"):
        raise ArgumentPathError("normals", "{arg} {path}: no such folder", path="nd")
