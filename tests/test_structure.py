"""The house rules of docs/ARCHITECTURE.md, checked on the source: no import cycles, no imports of another
module's underscore names, and the lower layers import nothing above them. Imports inside functions count."""

from __future__ import annotations

import ast
from collections import defaultdict
from pathlib import Path

PKG = Path(__file__).resolve().parents[1] / "tactool"


def _modules() -> dict[str, Path]:
    out = {}
    for p in PKG.rglob("*.py"):
        name = ".".join(p.relative_to(PKG.parent).with_suffix("").parts)
        out[name.removesuffix(".__init__")] = p
    return out


def _imports() -> tuple[dict[str, set[str]], list[str]]:
    """module -> the tactool modules it imports; and every `from x import _name` across modules."""
    mods = _modules()
    edges: dict[str, set[str]] = defaultdict(set)
    private = []
    for name, path in mods.items():
        pkg = name if path.name == "__init__.py" else name.rpartition(".")[0]
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom):
                base = pkg.split(".")[: len(pkg.split(".")) - node.level + 1] if node.level else []
                module = ".".join([*base, node.module] if node.module else base)
                if not module.startswith("tactool"):
                    continue
                for alias in node.names:
                    full = f"{module}.{alias.name}"
                    edges[name].add(full if full in mods else module)
                    if alias.name.startswith("_") and not alias.name.startswith("__"):
                        private.append(f"{name} imports {module}.{alias.name}")
            elif isinstance(node, ast.Import):
                edges[name].update(a.name for a in node.names if a.name.startswith("tactool"))
    return edges, private


def test_no_import_cycles() -> None:
    edges, _ = _imports()
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(m: str) -> None:
        state[m] = 1
        stack.append(m)
        for n in sorted(edges.get(m, ())):
            if state.get(n) == 1:
                raise AssertionError("import cycle: " + " -> ".join([*stack[stack.index(n):], n]))
            if n not in state:
                visit(n)
        stack.pop()
        state[m] = 2

    for m in sorted(edges):
        if m not in state:
            visit(m)


def test_no_private_imports() -> None:
    assert _imports()[1] == []


def _layer(module: str) -> str:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else ""


def test_lower_layers_import_nothing_above_them() -> None:
    edges, _ = _imports()
    allowed = {
        "core": {"core"},
        "files": {"files"},
        "errors": {"errors"},
        "dataset": {"dataset", "core", "files", "errors", "schemas", ""},  # "": tactool itself, for __version__
        "sources": {"sources", "decode", "core", "errors"},
        "messages": {"messages", "decode", "core"},
    }
    bad = [f"{m} imports {n}" for m, targets in edges.items() if _layer(m) in allowed
           for n in targets if _layer(n) not in allowed[_layer(m)]]
    assert bad == []
    cli_users = [m for m, targets in edges.items() if _layer(m) != "cli" and any(_layer(n) == "cli" for n in targets)]
    assert cli_users == ["tactool.__main__"]
