"""What the scenario tests share (test_scenario.py, test_scenario_faults.py, test_fuzz_readers.py): shipped scenario
documents, writing one to a file, and mutations of a document at a key path.

A path is a tuple of keys and list indices from the top of the document, e.g. ``("loads", 1, "schedule", 0)``.
"""

from __future__ import annotations

import copy
from pathlib import Path
from typing import Any, Callable, Sequence

import yaml
from hypothesis import strategies as st

from pvq_nodes.core.scenario import shipped_scenarios

#: The ways :func:`mutate` changes a document at a path.
MUTATIONS = ("replace", "delete", "add")


def shipped_dict(name: str) -> dict[str, Any]:
    """The parsed YAML of a shipped scenario (plain PyYAML, independent of the loader under test)."""
    return yaml.safe_load(shipped_scenarios()[name].read_text(encoding="utf-8"))


def write_scenario(directory: Path, data: Any, name: str = "bad.yaml") -> Path:
    """``data`` as ``directory/name``: a string as it is, anything else as YAML (keys in their order)."""
    path = directory / name
    path.write_text(data if isinstance(data, str) else yaml.safe_dump(data, sort_keys=False), encoding="utf-8")
    return path


def _parent(doc: Any, path: tuple) -> Any:
    node = doc
    for seg in path[:-1]:
        node = node[seg]
    return node


def set_at(path: tuple, value: Any) -> Callable[[dict], None]:
    """A mutation that sets the value at ``path`` (adding the last key if it is new)."""
    def mutate_doc(doc: dict) -> None:
        _parent(doc, path)[path[-1]] = value
    return mutate_doc


def delete_at(path: tuple) -> Callable[[dict], None]:
    """A mutation that deletes the entry at ``path``."""
    def mutate_doc(doc: dict) -> None:
        del _parent(doc, path)[path[-1]]
    return mutate_doc


def paths(value: Any, prefix: tuple = ()) -> list[tuple]:
    """Every path in ``value`` (depth first, ``prefix`` itself first)."""
    out = [prefix]
    if isinstance(value, dict):
        for k, v in value.items():
            out += paths(v, prefix + (k,))
    elif isinstance(value, list):
        for i, v in enumerate(value):
            out += paths(v, prefix + (i,))
    return out


def mutate(doc: Any, data: st.DataObject, values: st.SearchStrategy, keys: st.SearchStrategy,
           n_max: int = 3, ops: Sequence[str] = MUTATIONS) -> Any:
    """1 to ``n_max`` random changes of ``doc`` (in place; the result, which differs when the whole document was
    replaced): at a drawn path, one of ``ops``: replace the value (drawn from ``values``), delete it, add an entry
    next to it (in a dict a new key from ``keys``, in a list a value inserted before it), or -- ``"duplicate"`` --
    insert a copy of a list element before it (in a dict: add)."""
    for _ in range(data.draw(st.integers(1, n_max))):
        target = data.draw(st.sampled_from(paths(doc)))
        op = data.draw(st.sampled_from(list(ops)))
        if not target:
            if op == "replace":
                doc = data.draw(values)
            continue
        parent = _parent(doc, target)
        last = target[-1]
        if op == "replace":
            parent[last] = data.draw(values)
        elif op == "delete":
            del parent[last]
        elif op == "duplicate" and isinstance(parent, list):
            parent.insert(last, copy.deepcopy(parent[last]))
        elif isinstance(parent, dict):
            parent[data.draw(keys)] = data.draw(values)
        else:
            parent.insert(last, data.draw(values))
    return doc
