"""The package's import layers (docs/architecture.md, "Code layout"): every import goes downward.

core and process import nothing of pvq above them and no rclpy; ros adapts core to rclpy; nodes and report
sit on ros; launch on all of those; cli on top. Read from the source (ast), so a lazy import inside a function
counts as much as one at the top of a module.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[2] / "pvq_nodes" / "pvq_nodes"

#: What each layer may import from pvq (besides itself).
ALLOWED = {
    "core": set(),
    "process": set(),
    "ros": {"core", "process"},
    "nodes": {"core", "process", "ros"},
    "report": {"core", "process", "ros"},
    "launch": {"core", "process", "ros", "report"},
    "cli": {"core", "process", "ros", "report", "launch"},
}
#: Layers that must not import rclpy or the generated messages.
ROS_FREE = {"core", "process", "report"}


def imported_modules(path: Path) -> list[tuple[str, int]]:
    """The absolute module names ``path`` imports, with their line numbers."""
    package = list(path.relative_to(PACKAGE.parent).parts[:-1])     # the package the module is in
    names: list[tuple[str, int]] = []
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            names += [(alias.name, node.lineno) for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package[:len(package) - (node.level - 1)]
                names.append((".".join(base + ([node.module] if node.module else [])), node.lineno))
            else:
                names.append((node.module or "", node.lineno))
    return names


def layer_files() -> list[tuple[str, Path]]:
    return [(path.relative_to(PACKAGE).parts[0], path) for path in sorted(PACKAGE.rglob("*.py"))
            if len(path.relative_to(PACKAGE).parts) > 1]


def test_every_module_belongs_to_a_known_layer():
    assert {layer for layer, _ in layer_files()} == set(ALLOWED)


@pytest.mark.parametrize("layer", sorted(ALLOWED))
def test_imports_go_downward(layer):
    wrong = []
    for own, path in layer_files():
        if own != layer:
            continue
        for name, line in imported_modules(path):
            target = name.split(".")
            if target[0] == "pvq_nodes" and len(target) > 1 and target[1] != layer \
                    and target[1] not in ALLOWED[layer]:
                wrong.append(f"{path.relative_to(PACKAGE)}:{line} imports {name}")
            if layer in ROS_FREE and target[0] in ("rclpy", "pvq_msgs", "rosidl_runtime_py"):
                wrong.append(f"{path.relative_to(PACKAGE)}:{line} imports {name} (layer {layer} is ROS-free)")
    assert not wrong, "\n".join(wrong)


def test_relative_imports_resolve_inside_the_package():
    """The resolver above is what the other tests trust: a relative import resolves to a real module."""
    names = {name for _, path in layer_files() for name, _ in imported_modules(path)
             if name.startswith("pvq_nodes.")}
    for name in names:
        module = PACKAGE.parent.joinpath(*name.split("."))
        parent = module.parent
        assert module.with_suffix(".py").exists() or (module / "__init__.py").exists() \
            or parent.with_suffix(".py").exists() or (parent / "__init__.py").exists(), name
