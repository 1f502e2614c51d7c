"""The package's layout, checked from its source: every import points down
the pipeline, none reaches into another module's private names, no cycles."""
import ast
import os

import vsao_torch

ROOT = os.path.dirname(vsao_torch.__file__)

# Stage of each top-level module or folder: a module may import its own
# stage and those below it, never above (render -> voxel -> methods ->
# metrics -> testing -> bench -> cli). The Embree reference sits beside the
# voxelizer: both trace the mesh, and the method registry lists it.
STAGE = {"constants": 0, "errors": 0, "checks": 0, "arguments": 0, "io": 0, "camera": 1, "geometry": 2, "scenes": 2, "embree": 3, "render": 3, "voxel": 4,
         "reference": 4, "kernels": 4, "methods": 5, "metrics": 6, "testing": 7, "bench": 8, "dataset": 8, "cli": 9, "__main__": 10,
         "__init__": 10}


def _modules():
    for folder, _, files in os.walk(ROOT):
        for f in files:
            if f.endswith(".py"):
                path = os.path.join(folder, f)
                rel = os.path.relpath(path, ROOT)[:-3].replace(os.sep, ".")
                yield rel, ast.parse(open(path).read())


def _resolve(module, node):
    """The imported module of a relative ImportFrom, as a dotted path inside the package."""
    parts = module.split(".")
    package = parts[:-1] if not module.endswith("__init__") else parts[:-1]
    base = package[:len(package) - (node.level - 1)] if node.level > 1 else package
    return ".".join(base + ([node.module] if node.module else []))


def _imports(tree, module, top_level_only=False):
    """(node, imported module) of each relative import; ``from . import x`` imports module x."""
    nodes = tree.body if top_level_only else ast.walk(tree)
    for node in nodes:
        if isinstance(node, ast.ImportFrom) and node.level > 0:
            base = _resolve(module, node)
            for target in ([base] if node.module else [f"{base}.{a.name}".lstrip(".") for a in node.names]):
                yield node, target


def test_no_private_names_imported_across_modules():
    bad = []
    for module, tree in _modules():
        for node, target in _imports(tree, module):
            bad += [f"{module}: from {'.' * node.level}{node.module or ''} import {a.name}"
                    for a in node.names if a.name.startswith("_")]
    assert not bad, bad


def _oracle_on_call(module, node, target, top_level):
    """The one edge up the pipeline, by design: a kernel falls back to its torch oracle (a
    ``*_torch`` function of ``methods``) itself, importing it when called, never at import."""
    return module.startswith("kernels") and target.startswith("methods") and node not in top_level and \
        all(a.name.endswith("_torch") for a in node.names)


def test_every_import_points_down_the_pipeline():
    bad = []
    for module, tree in _modules():
        here = STAGE[module.split(".")[0]]
        top_level = set(tree.body)
        for node, target in _imports(tree, module):
            stage = STAGE[target.split(".")[0]] if target else STAGE["__init__"]
            if stage > here and not _oracle_on_call(module, node, target, top_level):
                bad.append(f"{module} (stage {here}) imports {target} (stage {stage})")
    assert not bad, bad


def test_no_import_cycles_at_module_level():
    graph = {}
    for module, tree in _modules():
        deps = set()
        for node, target in _imports(tree, module, top_level_only=True):
            deps.add(target)
            deps |= {f"{target}.{a.name}" for a in node.names}  # `from .voxel import grid` names a module
        graph[module.removesuffix(".__init__")] = deps
    graph = {m: {d for d in deps if d in graph and d != m} for m, deps in graph.items()}
    seen, stack = set(), []

    def visit(m):
        if m in stack:
            raise AssertionError("import cycle: " + " -> ".join(stack[stack.index(m):] + [m]))
        if m in seen:
            return
        stack.append(m)
        for d in graph[m]:
            if not (m.startswith(d + ".") or d.startswith(m + ".")):  # a package and its own submodules
                visit(d)
        stack.pop()
        seen.add(m)

    for m in graph:
        visit(m)


def _doc_python_blocks():
    """(file, code) of every ```python block of the README and docs/."""
    import glob
    import re

    repo = os.path.dirname(ROOT)
    for path in [os.path.join(repo, "README.md"), *sorted(glob.glob(os.path.join(repo, "docs", "*.md")))]:
        for code in re.findall(r"```python\n(.*?)```", open(path).read(), re.S):
            yield os.path.relpath(path, repo), code


def test_every_public_name_the_docs_use_is_exported():
    """``vs.NAME`` and ``from vsao_torch import NAME`` in the README's and
    docs' Python blocks name members of ``vsao_torch.__all__``, and every
    member of ``__all__`` exists."""
    import re

    import vsao_torch as vs

    assert all(hasattr(vs, name) for name in vs.__all__), [n for n in vs.__all__ if not hasattr(vs, n)]
    used = {}
    for path, code in _doc_python_blocks():
        for name in re.findall(r"\bvs\.([A-Za-z_]\w*)", code):
            used.setdefault(name, path)
        for names in re.findall(r"^from vsao_torch import \(?([\w, ]+)", code, re.M):
            for name in names.replace(" ", "").split(","):
                used.setdefault(name, path)
    assert used, "no python block names a public name: the docs' examples moved?"
    missing = {n: p for n, p in used.items() if n not in vs.__all__ and n not in ("kernels", "methods", "voxel")}
    assert not missing, f"used in the docs but not in vsao_torch.__all__: {missing}"
    for name in ("poster_ao", "write_ao", "read_depth", "view_cameras", "AddAO", "WithAO", "bake"):
        assert name in vs.__all__, name
    assert vs.PRESETS["fast"]["bins_per_radius"] == vs.PRESETS["fast"].bins_per_radius
    assert set(vs.PRESETS) >= {"fast", "balanced", "accurate", "poster"}
