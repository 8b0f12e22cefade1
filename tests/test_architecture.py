"""The layers of docs/architecture.md, read from the source: no import points right or round.

Every ``import pinowave.X`` and ``from pinowave.X import ...`` counts, also those inside
functions (a lazy import is still a dependency: the module cannot move without it).
"""

from __future__ import annotations

import ast
from pathlib import Path

import pinowave

# Left to right: a package may import only those to its left (docs/architecture.md).
LAYERS = [
    "errors",
    "configs",
    "optuna_internals",
    "commands",
    "physics",
    "metrics",
    "sensors",
    "data",
    "models",
    "training",
    "tracking",
    "workflows",
    "prediction",
    "tuning",
    "cli",
]

PACKAGE_ROOT = Path(pinowave.__file__).parent


def _layer_of(path: Path) -> str | None:
    parts = path.relative_to(PACKAGE_ROOT).with_suffix("").parts
    return None if parts == ("__init__",) else parts[0]


def _imported_layers(tree: ast.AST) -> set[tuple[str, int]]:
    found = set()
    for node in ast.walk(tree):
        names = []
        if isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names = [node.module]
        elif isinstance(node, ast.Import):
            names = [alias.name for alias in node.names]
        for name in names:
            parts = name.split(".")
            if parts[0] == "pinowave" and len(parts) > 1:
                found.add((parts[1], node.lineno))
    return found


def package_imports() -> dict[tuple[str, str], list[str]]:
    """(importing layer, imported layer) -> ``file:line`` of each such import, across layers."""
    edges: dict[tuple[str, str], list[str]] = {}
    for path in sorted(PACKAGE_ROOT.rglob("*.py")):
        source_layer = _layer_of(path)
        if source_layer is None:
            continue
        for target_layer, line in _imported_layers(ast.parse(path.read_text(), filename=str(path))):
            if target_layer != source_layer:
                where = f"{path.relative_to(PACKAGE_ROOT.parent)}:{line}"
                edges.setdefault((source_layer, target_layer), []).append(where)
    return edges


def test_every_module_belongs_to_a_declared_layer():
    layers = {_layer_of(path) for path in PACKAGE_ROOT.rglob("*.py")} - {None}
    assert layers <= set(LAYERS), f"packages missing from LAYERS: {sorted(layers - set(LAYERS))}"


def test_imports_point_only_to_the_left():
    rank = {layer: index for index, layer in enumerate(LAYERS)}
    wrong = {
        f"{source} -> {target}": places
        for (source, target), places in package_imports().items()
        if target in rank and rank[target] > rank[source]
    }
    assert not wrong, f"imports against the layer order: {wrong}"


def test_the_check_sees_lazy_imports_inside_functions():
    tree = ast.parse("def f():\n    from pinowave.tracking.models import log_model\n    import pinowave.data.reader\n")
    assert _imported_layers(tree) == {("tracking", 2), ("data", 3)}
