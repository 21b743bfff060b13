"""The package's import graph goes one way down: each module imports only its own layer or
layers beneath it, and no chain of imports comes back to where it started.

Read with ``ast`` from the source files; nothing is imported. Imports inside functions count.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

# Bottom first. A module belongs to the layer of the longest entry that is its name or the
# name of a package holding it; every module of the package must have one. ``mjx_ur5`` stands
# for the package's own ``__init__`` alone (it sets XLA flags and re-exports the env).
LAYERS: tuple[tuple[str, tuple[str, ...]], ...] = (
    ("base", ("mjx_ur5", "mjx_ur5._xla", "mjx_ur5.jsonutil", "mjx_ur5.messages",
              "mjx_ur5.kinematics", "mjx_ur5.env", "mjx_ur5.gym_env")),
    ("learner", ("mjx_ur5.learner",)),
    ("config", ("mjx_ur5.config",)),
    ("checkpoints", ("mjx_ur5.checkpoints",)),
    ("evaluation, baselines", ("mjx_ur5.evaluation", "mjx_ur5.baselines")),
    ("deploy", ("mjx_ur5.deploy",)),
    ("training", ("mjx_ur5.training",)),
    ("command lines", ("mjx_ur5.cli", "mjx_ur5.training.main", "mjx_ur5.evaluation.main",
                       "mjx_ur5.export", "mjx_ur5.sim2sim")),
)


def layer_of(module: str) -> int | None:
    """Index in ``LAYERS`` of ``module`` (a dotted name), by its longest listed prefix."""
    best, best_len = None, -1
    for index, (_, prefixes) in enumerate(LAYERS):
        for prefix in prefixes:
            inside = module.startswith(prefix + ".") and prefix != "mjx_ur5"
            if (module == prefix or inside) and len(prefix) > best_len:
                best, best_len = index, len(prefix)
    return best


def modules(root: Path) -> dict[str, Path]:
    """Dotted name -> file of every module of the ``mjx_ur5`` package below ``root``."""
    out = {}
    for path in sorted((root / "mjx_ur5").rglob("*.py")):
        parts = list(path.relative_to(root).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts.pop()
        out[".".join(parts)] = path
    return out


def imports(name: str, path: Path, known: set[str]) -> list[tuple[int, str]]:
    """(line, module) of every ``mjx_ur5`` module that module ``name`` imports.

    ``from package import x`` names the submodule ``package.x`` where there is one.
    """
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            found += [(node.lineno, alias.name) for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join([*anchor, *([base] if base else [])])
            for alias in node.names:
                sub = f"{base}.{alias.name}"
                found.append((node.lineno, sub if sub in known else base))
    return [(line, m) for line, m in found if m == "mjx_ur5" or m.startswith("mjx_ur5.")]


def violations(root: Path) -> list[str]:
    """Every import from a lower layer to a higher one, every module without a layer, and
    every import cycle, as readable lines; empty when the layering holds."""
    found = modules(root)
    graph: dict[str, set[str]] = {}
    out = []
    for name, path in found.items():
        mine = layer_of(name)
        if mine is None:
            out.append(f"{name} has no layer: add it to LAYERS")
            continue
        graph[name] = set()
        for line, target in imports(name, path, set(found)):
            graph[name].add(target)
            theirs = layer_of(target)
            if theirs is not None and theirs > mine:
                out.append(f"{path.relative_to(root)}:{line}: {name} ({LAYERS[mine][0]}) "
                           f"imports {target} ({LAYERS[theirs][0]}), a higher layer")
    out += [f"import cycle: {' -> '.join(cycle)}" for cycle in cycles(graph)]
    return out


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """One cycle (first node repeated at the end) through each node that lies on one."""
    done: set[str] = set()
    out = []

    def visit(node: str, path: list[str]) -> None:
        if node in path:
            out.append(path[path.index(node):] + [node])
            return
        if node in done:
            return
        for nxt in sorted(graph.get(node, ())):
            visit(nxt, [*path, node])
        done.add(node)

    for node in sorted(graph):
        visit(node, [])
    return out


def test_the_package_imports_one_way_down():
    assert violations(ROOT) == []


def test_every_layer_entry_names_a_module_or_a_folder_of_them():
    names = set(modules(ROOT))
    for _, prefixes in LAYERS:
        for prefix in prefixes:
            assert any(n == prefix or n.startswith(prefix + ".") for n in names), \
                f"LAYERS names {prefix}, which holds no module"


def _tree(tmp_path: Path, files: dict[str, str]) -> Path:
    for name, text in {"mjx_ur5/__init__.py": "", **files}.items():
        path = tmp_path / name
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)
    return tmp_path


@pytest.mark.parametrize("text", [
    "from mjx_ur5.training.loop import make_iteration\n",
    "import mjx_ur5.training.loop\n",
    "def f():\n    from mjx_ur5.training import loop\n",
    "from ..training import loop\n",
])
def test_the_checker_catches_evaluation_importing_training(tmp_path, text):
    root = _tree(tmp_path, {"mjx_ur5/training/__init__.py": "",
                            "mjx_ur5/training/loop.py": "from mjx_ur5.env import reach\n",
                            "mjx_ur5/env/__init__.py": "", "mjx_ur5/env/reach.py": "",
                            "mjx_ur5/evaluation/__init__.py": "",
                            "mjx_ur5/evaluation/evaluate.py": text})
    found = violations(root)
    assert len(found) == 1, found
    assert "mjx_ur5.evaluation.evaluate (evaluation, baselines) imports mjx_ur5.training" \
        in found[0]


def test_the_checker_passes_downward_imports_and_flags_cycles_and_strays(tmp_path):
    root = _tree(tmp_path, {"mjx_ur5/env/__init__.py": "from mjx_ur5.env import reach\n",
                            "mjx_ur5/env/reach.py": "import numpy\nfrom mjx_ur5 import env\n",
                            "mjx_ur5/training/__init__.py": "",
                            "mjx_ur5/training/run.py": "from mjx_ur5.env.reach import x\n",
                            "mjx_ur5/stray.py": ""})
    assert sorted(violations(root)) == [
        "import cycle: mjx_ur5.env -> mjx_ur5.env.reach -> mjx_ur5.env",
        "mjx_ur5.stray has no layer: add it to LAYERS",
    ]
