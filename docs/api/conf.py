"""Sphinx configuration of the API reference, built from the docstrings.

Build (warnings are errors; tests/test_api_docs.py builds it the same way)::

    python -m sphinx -W -b html docs/api docs/_build/api

Nothing is downloaded at build time: no intersphinx, and MathJax is only
referenced by the pages (the browser fetches it to show the math).
"""
from __future__ import annotations

import ast
import functools
import importlib
import importlib.util
import os
import sys

from docutils import nodes
from docutils.parsers.rst import Directive
from docutils.statemachine import StringList
from sphinx.util import logging

# The checkout's package, not an installed one (the worktree's PYTHONPATH does the same).
sys.path.insert(0, os.path.abspath(os.path.join(os.path.dirname(__file__), "..", "..")))

import vsao_torch  # noqa: E402

project = "vsao_torch"
author = "the vsao_torch authors"
release = version = vsao_torch.__version__
copyright = "the vsao_torch authors"

extensions = ["sphinx.ext.autodoc", "sphinx.ext.autosummary", "sphinx.ext.napoleon", "sphinx.ext.mathjax"]
exclude_patterns = ["README.md", "_build"]
html_theme = "alabaster"
html_static_path: list[str] = []
templates_path: list[str] = []

# Google style (kornia's): Args, Returns, Raises, and kornia's "Shape" (tensor shapes) with
# "Math" (the estimator), both prose: generic sections (a heading and the text as written;
# "params_style" read "depth (B, 1, H, W), ..." as an argument named depth).
napoleon_google_docstring = True
napoleon_numpy_docstring = False
napoleon_custom_sections = ["Shape", "Math"]
napoleon_use_rtype = False

autodoc_member_order = "bysource"
# Hints beside the arguments the docstring documents (the signature stays short); an
# argument the docstring leaves out gains no line of its own.
autodoc_typehints = "description"
autodoc_typehints_description_target = "documented"
# No "members" default: Sphinx 9 lets a default True override a directive's own member list,
# and each page names its members (the Module directive below); every public name shows, with
# a docstring or without (dataclass fields, NamedTuple fields).
autodoc_default_options = {"undoc-members": True}
autosummary_generate = False  # the flat page's tables link to the module pages; no stub pages


def _escape_each_name(escape):
    """The docstrings document several arguments in one entry ("radius, **kwargs: ..."):
    napoleon's Google parser escapes a leading ``*`` of the entry only (its NumPy parser
    splits on ", " first), so the ``**`` of a later name read as RST emphasis. Split here too."""

    def each(self, name):
        return ", ".join(escape(self, part) for part in name.split(", "))

    return each


from sphinx.ext.napoleon.docstring import GoogleDocstring  # noqa: E402

GoogleDocstring._escape_args_and_kwargs = _escape_each_name(GoogleDocstring._escape_args_and_kwargs)


def _whole_description(self):
    """An attribute's or a constant's docstring, all of it the description. napoleon reads a
    first line "X: Y" as type X and description Y, and the ``#:`` comments here are prose
    ("What serves CPU tensors: "numba" or "torch""): X would vanish into a bogus type."""
    lines = [self._lines.next(), *self._dedent(self._consume_to_end())]
    return "", self.__class__(lines, self._config).lines()


GoogleDocstring._consume_inline_attribute = _whole_description


@functools.lru_cache(maxsize=None)
def _tree(path: str) -> ast.Module:
    """A module's source, parsed once (every name of its ``__all__`` asks: seconds, uncached)."""
    with open(path, encoding="utf-8") as f:
        return ast.parse(f.read())


def _top_level(body):
    """A module's statements, those inside a top-level ``if``/``try``/``with`` included."""
    for node in body:
        yield node
        for block in ("body", "orelse", "finalbody", "handlers"):
            if not isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
                yield from _top_level(getattr(node, block, []))


def definition(modname: str, name: str) -> str | None:
    """Where ``modname.name`` is defined, as ``module.name`` (the name it has there),
    following ``from .x import y as name`` down (data such as ``PRESETS`` carries no
    ``__module__``); None where ``modname`` neither defines nor imports it at its top level."""
    module = importlib.import_module(modname)
    for node in _top_level(_tree(module.__file__).body):
        if isinstance(node, (ast.FunctionDef, ast.ClassDef)) and node.name == name:
            return f"{modname}.{name}"
        if isinstance(node, ast.Assign) and any(isinstance(t, ast.Name) and t.id == name for t in node.targets):
            return f"{modname}.{name}"
        if isinstance(node, (ast.AnnAssign, ast.AugAssign)) and getattr(node.target, "id", None) == name:
            return f"{modname}.{name}"
        if isinstance(node, ast.ImportFrom):
            for alias in node.names:
                if (alias.asname or alias.name) == name:  # `from ..constants import SSAO_NEARER as NEARER`
                    package = modname if module.__file__.endswith("__init__.py") else modname.rpartition(".")[0]
                    source = importlib.util.resolve_name("." * node.level + (node.module or ""), package)
                    return definition(source, alias.name)
    return None


def _nested(directive, lines):
    container = nodes.container()
    directive.state.nested_parse(StringList(lines, source=directive.arguments[0] if directive.arguments else "vsao_torch"),
                                 directive.content_offset, container)
    return container.children


class Module(Directive):
    """``automodule`` of a module's ``__all__``, less what it re-exports from another
    module: each object is documented once, on the page of the module that defines
    it, so no description is duplicated (and none is left out: the package's own
    lists say what is public)."""

    required_arguments = 1

    def run(self):
        modname = self.arguments[0]
        module = importlib.import_module(modname)
        where = {n: definition(modname, n) for n in module.__all__}
        names = [n for n, m in where.items() if m == f"{modname}.{n}"]
        for n, m in where.items():  # a public name found nowhere would vanish from the reference unseen
            if m is None and not hasattr(module, "__getattr__"):
                logging.getLogger(__name__).warning(f"{modname}.__all__ names {n!r}, which it neither defines nor imports",
                                                    location=(self.state.document.current_source, self.lineno))
        lines = [f".. automodule:: {modname}"]
        lines += [f"   :members: {', '.join(names)}"] if names else ["   :no-members:"]
        return _nested(self, lines)


class FlatAPI(Directive):
    """A summary table of every name of ``vsao_torch.__all__``, in its order, each
    linked to its entry on the page of the module that defines it: the list is
    read from the package, so a name added there cannot be left out here."""

    def run(self):
        lines = [".. autosummary::", "   :nosignatures:", ""]
        # relative to the page's module, vsao_torch (autosummary asks it), so that the
        # summaries' own references (:func:`voxel_ao`) resolve as vsao_torch.voxel_ao does
        for name in vsao_torch.__all__:
            where = definition("vsao_torch", name)
            if where is None:
                logging.getLogger(__name__).warning(f"vsao_torch.__all__ names {name!r}, which it neither defines "
                                                    "nor imports", location=(self.state.document.current_source,
                                                                             self.lineno))
                continue
            lines.append(f"   ~{where.removeprefix('vsao_torch.')}")
        return _nested(self, lines)


def _link_reexport(app, env, node, contnode):
    """A cross-reference to a name where it is imported (``:func:`ssao``` in the registry,
    ``vsao_torch.voxel_ao``) links to its one entry, where it is defined."""
    if node.get("refdomain") != "py":
        return None
    target, modname = node["reftarget"].lstrip(".~"), node.get("py:module")
    for name in ([f"{modname}.{target}"] if modname else []) + [target]:
        module, _, attr = name.rpartition(".")
        try:
            where = definition(module, attr) if module.startswith("vsao_torch") else None
        except (ImportError, AttributeError, TypeError):  # not a module: a class's member, say
            continue
        if where and where != name:
            return env.domains["py"].resolve_xref(env, node["refdoc"], app.builder, node["reftype"], where, node,
                                                  contnode)
    return None


def setup(app):
    app.connect("missing-reference", _link_reexport)
    app.add_directive("vsao-flat-api", FlatAPI)
    app.add_directive("vsao-module", Module)
