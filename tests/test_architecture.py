"""Architecture rules of issue 11: small modules, no import cycle, ``ckernel`` a leaf.

The import graph is read from the source with :mod:`ast` (nothing is imported). It
counts every import of a gpmap3d module wherever it is written: at module level, inside
functions (deferred imports only hide a cycle, they do not remove it) and under
``if TYPE_CHECKING:`` (a type-only import is still a dependency of the module's meaning).
An edge goes to the module named: ``from .io import jsonfile`` is an edge to
``gpmap3d.io.jsonfile``, ``from .io import write_json`` one to ``gpmap3d.io`` (the
package's ``__init__``). The parent packages that Python initialises on the way are not
edges: every submodule would otherwise depend on ``gpmap3d/__init__.py``.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE_DIR = Path(__file__).resolve().parents[1] / "src" / "gpmap3d"
MAX_LINES = 500


def module_files(package_dir: Path) -> dict[str, Path]:
    """Dotted module name -> source file, for every ``.py`` file under ``package_dir``."""
    root = package_dir.name
    out = {}
    for path in sorted(package_dir.rglob("*.py")):
        parts = [root, *path.relative_to(package_dir).with_suffix("").parts]
        if parts[-1] == "__init__":
            parts.pop()
        out[".".join(parts)] = path
    return out


def extension_modules(package_dir: Path) -> set[str]:
    """Compiled modules (``_ckernel.c`` -> ``gpmap3d._ckernel``), built or not: leaves."""
    root = package_dir.name
    names = set()
    for pattern in ("*.c", "*.so", "*.pyd"):
        for path in package_dir.rglob(pattern):
            stem = path.name.split(".")[0]
            names.add(".".join([root, *path.parent.relative_to(package_dir).parts, stem]))
    return names


def imports_of(name: str, path: Path, modules: set[str]) -> set[str]:
    """The modules in ``modules`` that module ``name`` (source ``path``) imports."""
    root = name.split(".")[0]
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found = set()

    def resolve(dotted: str) -> str | None:
        # the longest prefix that is a module: `import gpmap3d.io.jsonfile as j` -> that file
        parts = dotted.split(".")
        for n in range(len(parts), 0, -1):
            if ".".join(parts[:n]) in modules:
                return ".".join(parts[:n])
        return None

    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"), str(path))):
        if isinstance(node, ast.Import):
            for alias in node.names:
                if alias.name.split(".")[0] == root:
                    found.add(resolve(alias.name))
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[: len(base) - (node.level - 1)]
                if not base:
                    raise AssertionError(f"{path}: relative import beyond the top package")
                target = ".".join(base + ([node.module] if node.module else []))
            elif node.module and node.module.split(".")[0] == root:
                target = node.module
            else:
                continue
            for alias in node.names:
                # `from . import x` / `from .io import jsonfile`: the submodule when it is one
                sub = f"{target}.{alias.name}"
                found.add(sub if sub in modules else resolve(target))
    found.discard(None)
    return found


def import_graph(package_dir: Path) -> dict[str, set[str]]:
    """Module -> the package modules it imports (extension modules have no edges)."""
    files = module_files(package_dir)
    modules = set(files) | extension_modules(package_dir)
    graph = {name: imports_of(name, path, modules) for name, path in files.items()}
    graph.update({name: set() for name in modules - set(files)})
    return graph


def find_cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """One cycle path ``[a, b, ..., a]`` per strongly connected component that has one."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    components = []

    def strongconnect(v: str) -> None:  # Tarjan
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph[v]):
            if w not in index:
                strongconnect(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = set()
            while True:
                w = stack.pop()
                on_stack.discard(w)
                comp.add(w)
                if w == v:
                    break
            if len(comp) > 1 or v in graph[v]:
                components.append(comp)

    for v in sorted(graph):
        if v not in index:
            strongconnect(v)
    return [cycle_in(graph, comp) for comp in components]


def cycle_in(graph: dict[str, set[str]], comp: set[str]) -> list[str]:
    """A shortest cycle through the first module of a strongly connected component."""
    start = min(comp)
    paths = {start: [start]}
    frontier = [start]
    while frontier:  # breadth-first inside the component, back to `start`
        nxt = []
        for v in frontier:
            for w in sorted(graph[v] & comp):
                if w == start:
                    return [*paths[v], start]
                if w not in paths:
                    paths[w] = [*paths[v], w]
                    nxt.append(w)
        frontier = nxt
    raise AssertionError("not a cycle")  # pragma: no cover


# --- the rules, on the real package ---------------------------------------------------


def test_no_module_is_longer_than_500_lines():
    long = {
        str(path.relative_to(PACKAGE_DIR.parent)): n
        for path in module_files(PACKAGE_DIR).values()
        if (n := len(path.read_text(encoding="utf-8").splitlines())) > MAX_LINES
    }
    assert not long, f"modules over {MAX_LINES} lines: {long}"


def test_no_import_cycle_in_the_package():
    cycles = find_cycles(import_graph(PACKAGE_DIR))
    assert not cycles, "import cycles:\n" + "\n".join(" -> ".join(c) for c in cycles)


def test_ckernel_is_a_leaf():
    # Its one import from the package is its own compiled extension.
    graph = import_graph(PACKAGE_DIR)
    assert graph["gpmap3d.ckernel"] <= {"gpmap3d._ckernel"}, graph["gpmap3d.ckernel"]
    assert "gpmap3d._ckernel" in graph


def test_kernels_dispatches_to_ckernel():
    graph = import_graph(PACKAGE_DIR)
    assert "gpmap3d.ckernel" in graph["gpmap3d.kernels"]
    assert "gpmap3d.config" in graph["gpmap3d.kernels"]


# --- the graph reader itself, on a made-up package ------------------------------------


def write_package(tmp_path: Path, files: dict[str, str]) -> Path:
    root = tmp_path / "pkg"
    for rel, text in files.items():
        path = root / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)
    return root


def test_graph_resolves_every_form_of_import(tmp_path):
    root = write_package(
        tmp_path,
        {
            "__init__.py": "from .a import f\n",
            "a.py": "import os\nfrom . import b, helper_name\nimport pkg.sub.deep as d\n",
            "b.py": "def g():\n    from .sub import deep\n    from pkg.sub import thing\n",
            "c.py": "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from .a import f\n",
            "sub/__init__.py": "",
            "sub/deep.py": "from .. import c\nfrom ..sub import other_name\nfrom ._ext import z\n",
            "sub/_ext.c": "",
        },
    )
    assert import_graph(root) == {
        "pkg": {"pkg.a"},
        "pkg.a": {"pkg.b", "pkg", "pkg.sub.deep"},
        "pkg.b": {"pkg.sub.deep", "pkg.sub"},
        "pkg.c": {"pkg.a"},
        "pkg.sub": set(),
        "pkg.sub.deep": {"pkg.c", "pkg.sub", "pkg.sub._ext"},
        "pkg.sub._ext": set(),
    }


def test_cycles_are_found_and_reported_as_paths(tmp_path):
    root = write_package(
        tmp_path,
        {
            "__init__.py": "",
            "a.py": "from . import b\n",
            "b.py": "def later():\n    from .c import x\n",  # a deferred import still counts
            "c.py": "import pkg.a\n",
            "d.py": "from . import a\n",  # depends on the cycle, is not in it
        },
    )
    assert find_cycles(import_graph(root)) == [["pkg.a", "pkg.b", "pkg.c", "pkg.a"]]


@pytest.mark.parametrize(
    ("graph", "cycles"),
    [
        ({"x": {"y"}, "y": set()}, []),
        ({"x": {"x"}}, [["x", "x"]]),
        ({"x": {"y"}, "y": {"x"}, "z": {"w"}, "w": {"z"}}, [["x", "y", "x"], ["w", "z", "w"]]),
    ],
)
def test_find_cycles(graph, cycles):
    assert sorted(find_cycles(graph)) == sorted(cycles)
