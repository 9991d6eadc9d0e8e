"""The import graph: no circle between files or folders and no arrow back up the layers.

Every import counts, at module level or inside a function (a function-level import is still a
dependency: it only moves the moment it fails). The layer order is docs/architecture.md's
("Layers"); ``LAYERS`` below is that table. The checker's own tests (a synthetic tree with a
circle through function-level imports and an upward arrow) show it would fail on the tree of
issue 18, where the layering test read module-level imports only and passed.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ("controllers", "haptic", "viewer")

#: Lowest first; a module belongs to the layer of its longest matching prefix. An import may point
#: to its own layer (no circle allowed) or to a lower one, never to a higher one.
LAYERS: tuple[tuple[str, tuple[str, ...]], ...] = (
    ("controllers", ("controllers",)),
    ("haptic core", ("haptic",)),
    ("drivers", ("haptic.drivers", "haptic.tele")),  # haptic.tele: the slave's link, a driver of its own
    ("experiments", ("haptic.experiments", "haptic.sweep", "haptic.bench", "haptic.analysis")),
    ("viewer", ("viewer",)),
    ("command line", ("haptic.cli", "haptic.__main__")),
)


# ------------------------------------------------------------------------------ the checker
def module_names(root: Path, packages=PACKAGES) -> dict[str, Path]:
    """Dotted module name -> file, for every ``.py`` under the packages."""
    mods = {}
    for pkg in packages:
        for p in (root / pkg).rglob("*.py"):
            rel = p.relative_to(root).with_suffix("")
            mods[".".join(rel.parts[:-1] if rel.name == "__init__" else rel.parts)] = p
    return mods


def imports_of(path: Path, name: str) -> set[str]:
    """Every module ``path`` imports, wherever the statement is (module level, function, class)."""
    is_pkg = path.name == "__init__.py"
    out: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:  # relative: resolve against this module's package
                base = name.split(".") if is_pkg else name.split(".")[:-1]
                base = base[: len(base) - (node.level - 1)]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            out.add(mod)
            out.update(f"{mod}.{a.name}" for a in node.names)  # ``from pkg import submodule``
    return out


def import_graph(root: Path, packages=PACKAGES) -> dict[str, set[str]]:
    """Module -> the modules of these packages it imports."""
    mods = module_names(root, packages)
    graph = {}
    for name, p in mods.items():
        deps = set()
        for imp in imports_of(p, name):
            while imp and imp not in mods:
                imp = imp.rpartition(".")[0]
            if imp and imp != name:
                deps.add(imp)
        graph[name] = deps
    return graph


def layer_of(module: str, layers=LAYERS) -> int:
    best, rank = -1, None
    for i, (_, prefixes) in enumerate(layers):
        for pre in prefixes:
            if (module == pre or module.startswith(pre + ".")) and len(pre) > best:
                best, rank = len(pre), i
    if rank is None:
        raise KeyError(f"{module} is in no layer")
    return rank


def upward_arrows(graph: dict[str, set[str]], layers=LAYERS) -> list[str]:
    out = []
    for mod, deps in sorted(graph.items()):
        for d in sorted(deps):
            lm, ld = layer_of(mod, layers), layer_of(d, layers)
            if ld > lm:
                out.append(f"{mod} ({layers[lm][0]}) imports {d} ({layers[ld][0]})")
    return out


def cycles(edges: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components of more than one node (Tarjan, iterative)."""
    index, low, on, stack, sccs = {}, {}, set(), [], []
    counter = 0
    for root in sorted(edges):
        if root in index:
            continue
        work = [(root, iter(sorted(edges.get(root, ()))))]
        index[root] = low[root] = counter
        counter += 1
        stack.append(root)
        on.add(root)
        while work:
            v, it = work[-1]
            for w in it:
                if w not in index:
                    index[w] = low[w] = counter
                    counter += 1
                    stack.append(w)
                    on.add(w)
                    work.append((w, iter(sorted(edges.get(w, ())))))
                    break
                if w in on:
                    low[v] = min(low[v], index[w])
            else:
                work.pop()
                if work:
                    low[work[-1][0]] = min(low[work[-1][0]], low[v])
                if low[v] == index[v]:
                    comp = []
                    while True:
                        w = stack.pop()
                        on.discard(w)
                        comp.append(w)
                        if w == v:
                            break
                    if len(comp) > 1:
                        sccs.append(sorted(comp))
    return sccs


def file_edges(graph: dict[str, set[str]], root: Path) -> dict[str, set[str]]:
    """The graph without a package ``__init__``'s re-exports of its own submodules."""
    def is_pkg(m):
        return (root / m.replace(".", "/") / "__init__.py").exists()

    return {m: {d for d in deps if not (d.startswith(m + ".") and is_pkg(m))} for m, deps in graph.items()}


def folder_of(module: str, root: Path) -> str:
    """The folder a module stands for in the folder graph: a sub-package of a top package
    (``haptic.drivers``, ``haptic.experiments``) as one node, a file directly in a top package as
    itself."""
    parts = module.split(".")
    if len(parts) >= 2 and (root / parts[0] / parts[1] / "__init__.py").exists():
        return ".".join(parts[:2])
    return module


def folder_edges(graph: dict[str, set[str]], root: Path) -> dict[str, set[str]]:
    out: dict[str, set[str]] = {}
    for m, deps in graph.items():
        fm = folder_of(m, root)
        node = out.setdefault(fm, set())
        for d in deps:
            fd = folder_of(d, root)
            # a top package's __init__ is no folder of its own: skip ``pkg -> pkg.sub`` re-exports
            if fd != fm and not (fd.startswith(fm + ".") and "." not in fm):
                node.add(fd)
    return out


def check(root: Path, packages=PACKAGES, layers=LAYERS) -> list[str]:
    """Every violation in words (empty: the tree is layered)."""
    graph = import_graph(root, packages)
    problems = upward_arrows(graph, layers)
    problems += [f"import circle between files: {' <-> '.join(c)}" for c in cycles(file_edges(graph, root))]
    # a circle of plain files is reported above; here the ones through a sub-package
    problems += [f"import circle between folders: {' <-> '.join(c)}" for c in cycles(folder_edges(graph, root))
                 if any((root / m.replace(".", "/") / "__init__.py").exists() for m in c)]
    return problems


# ------------------------------------------------------------------------------ the tree
def test_the_tree_is_layered_counting_imports_inside_functions():
    problems = check(ROOT)
    assert not problems, "\n".join(problems)


def test_every_module_is_in_a_layer():
    for name in module_names(ROOT):
        layer_of(name)


def test_no_module_is_over_700_lines():
    long = {str(p.relative_to(ROOT)): n for p in module_names(ROOT).values()
            if (n := len(p.read_text().splitlines())) > 700}
    assert not long, long


# ------------------------------------------------------------------------------ the checker itself
def _tree(tmp_path: Path, files: dict[str, str]) -> Path:
    for rel, text in files.items():
        p = tmp_path / rel
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(text)
    return tmp_path


_SYNTH_LAYERS = (("low", ("pkg",)), ("sub", ("pkg.sub",)), ("top", ("pkg.top",)))


def test_checker_finds_a_circle_through_function_level_imports(tmp_path):
    # issue 18's circle in miniature: two files that import each other only inside functions
    root = _tree(tmp_path, {
        "pkg/__init__.py": "",
        "pkg/a.py": "def f():\n    from pkg.b import g\n    return g\n",
        "pkg/b.py": "def g():\n    from pkg import a\n    return a\n",
    })
    problems = check(root, ("pkg",), _SYNTH_LAYERS)
    assert problems == ["import circle between files: pkg.a <-> pkg.b"], problems


def test_checker_finds_an_upward_arrow_inside_a_function(tmp_path):
    # issue 18's ``loop.py -> drivers/types`` in miniature
    root = _tree(tmp_path, {
        "pkg/__init__.py": "",
        "pkg/loop.py": "class DeviceMaster:\n    def __init__(self):\n        from pkg.sub.types import S\n",
        "pkg/sub/__init__.py": "",
        "pkg/sub/types.py": "S = 1\n",
    })
    problems = check(root, ("pkg",), _SYNTH_LAYERS)
    assert problems == ["pkg.loop (low) imports pkg.sub.types (sub)"], problems


def test_checker_finds_a_circle_between_folders(tmp_path):
    # two sub-packages whose files import each other without a file-level circle
    root = _tree(tmp_path, {
        "pkg/__init__.py": "",
        "pkg/sub/__init__.py": "",
        "pkg/sub/a.py": "import pkg.top.b\n",
        "pkg/sub/c.py": "",
        "pkg/top/__init__.py": "",
        "pkg/top/b.py": "def f():\n    from .. import sub\n    from ..sub import c\n",
    })
    problems = check(root, ("pkg",), (("low", ("pkg",)), ("mid", ("pkg.sub", "pkg.top"))))
    assert problems == ["import circle between folders: pkg.sub <-> pkg.top"], problems


def test_checker_passes_a_layered_tree_and_package_reexports(tmp_path):
    root = _tree(tmp_path, {
        "pkg/__init__.py": "",
        "pkg/core.py": "import numpy\n",
        "pkg/sub/__init__.py": "from pkg.sub.types import S\n",
        "pkg/sub/types.py": "from pkg import core\nS = 1\n",
        "pkg/top/__init__.py": "",
        "pkg/top/cmd.py": "def main():\n    from pkg.sub import S\n    import pkg.core\n",
    })
    assert check(root, ("pkg",), _SYNTH_LAYERS) == []


@pytest.mark.parametrize("module, layer", [
    ("controllers.design", "controllers"), ("haptic.loop", "haptic core"), ("haptic.drivers.types", "drivers"),
    ("haptic.sweep.cli", "experiments"), ("haptic.bench", "experiments"), ("viewer.session", "viewer"),
    ("haptic.cli", "command line"),
])
def test_layers_are_the_documented_ones(module, layer):
    assert LAYERS[layer_of(module)][0] == layer


def test_checker_finds_issue_18s_circle_and_arrows_on_a_replica(tmp_path):
    """The tree of issue 18 in miniature, each import as it was (inside functions): the checker
    reports the four-file circle and the arrows back up that the old test let through."""
    root = _tree(tmp_path, {
        "haptic/__init__.py": "",
        "haptic/bilateral.py": "def bench_bilateral():\n    from haptic.bench import _bilateral_config\n",
        "haptic/bench.py": ("def f():\n    from haptic.experiments.table1 import run_table1\n"
                            "    from haptic.sweep import METRIC_SIGNALS\n    from haptic.bilateral import default_params\n"),
        "haptic/sweep.py": "def build_params():\n    from haptic.experiments.table1 import default_params\n",
        "haptic/loop.py": "class DeviceMaster:\n    def __init__(self):\n        from haptic.drivers.types import DeviceState\n",
        "haptic/experiments/__init__.py": "",
        "haptic/experiments/table1.py": ("from haptic.bilateral import default_params\n"
                                         "def _metrics():\n    from haptic.sweep import limit_cycle_metrics\n"),
        "haptic/drivers/__init__.py": "",
        "haptic/drivers/types.py": "DeviceState = 1\n",
        "haptic/drivers/cli.py": "def _run():\n    from haptic.experiments.pulses import pulse_loop\n",
        "haptic/experiments/pulses.py": "from haptic.loop import DeviceMaster\n",
    })
    problems = check(root, ("haptic",))
    assert "haptic.bilateral (haptic core) imports haptic.bench (experiments)" in problems
    assert "haptic.loop (haptic core) imports haptic.drivers.types (drivers)" in problems
    assert "haptic.drivers.cli (drivers) imports haptic.experiments.pulses (experiments)" in problems
    assert ("import circle between files: haptic.bench <-> haptic.bilateral <-> haptic.experiments.table1 <-> "
            "haptic.sweep") in problems


def test_the_split_commands_keep_their_help():
    """A package's submodule docstring is not its command's help: ``haptic pulses --help`` still
    describes the experiment and its metrics, as the module did before the split."""
    from haptic.cli import build_parser

    sub = build_parser().subcommands
    assert "Metrics (per run)" in sub["pulses"].description
    assert "spiral" in sub["table1"].description.lower() and "study" in sub["sweep"].description.lower()
