"""The YAML dialect of scenario files: PyYAML's safe loader with two changes, and the parse that keeps lines.

``1e-3``, ``5E3`` and ``1.5e3`` are numbers (YAML 1.1 would read the first two as strings), and a duplicate key
in one mapping is an error (PyYAML would keep the last). :func:`parse_yaml` returns the node tree beside the
data so that errors can name a line; every YAML problem becomes a :class:`ScenarioError`.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import yaml

from .errors import ScenarioError

__all__ = ["EXP_FLOAT_RE", "ScenarioLoader", "parse_yaml"]


class ScenarioLoader(yaml.SafeLoader):
    """SafeLoader that reads ``1e-3`` / ``1.5e3`` as floats and rejects duplicate mapping keys."""

    def construct_mapping(self, node: yaml.MappingNode, deep: bool = False) -> dict:
        if isinstance(node, yaml.MappingNode):
            seen: set = set()
            for key_node, _ in node.value:
                if isinstance(key_node, yaml.ScalarNode):
                    key = (key_node.tag, key_node.value)
                    if key in seen:
                        raise yaml.constructor.ConstructorError(
                            "while constructing a mapping", node.start_mark,
                            f"found duplicate key {key_node.value!r}", key_node.start_mark)
                    seen.add(key)
        return super().construct_mapping(node, deep=deep)


EXP_FLOAT_RE = re.compile(r"^[-+]?[0-9][0-9_]*(?:\.[0-9_]*)?[eE][-+]?[0-9]+$")
ScenarioLoader.add_implicit_resolver("tag:yaml.org,2002:float", EXP_FLOAT_RE, list("-+0123456789"))


def parse_yaml(text: str, path: Path, display: str) -> tuple[Any, yaml.Node | None]:
    """The document and its node tree (for line numbers). YAML errors become :class:`ScenarioError`."""
    try:
        loader = ScenarioLoader(text)
        try:
            root = loader.get_single_node()
            data = loader.construct_document(root) if root is not None else None
        finally:
            loader.dispose()
    except yaml.MarkedYAMLError as exc:
        mark = exc.problem_mark or exc.context_mark
        problem = " ".join(str(exc.problem or exc.context or "invalid YAML").split())
        line = mark.line + 1 if mark is not None else None
        raise ScenarioError(path, "", f"invalid YAML: {problem}", line, display) from None
    except yaml.YAMLError as exc:
        raise ScenarioError(path, "", f"invalid YAML: {' '.join(str(exc).split())}", display=display) from None
    except RecursionError:
        raise ScenarioError(path, "", "invalid YAML: nested too deeply", display=display) from None
    except (AttributeError, TypeError, ValueError) as exc:
        # PyYAML's constructors fail outside YAMLError on explicit tags they cannot apply: ``!!timestamp`` on a
        # mapping raises AttributeError inside the timestamp constructor
        raise ScenarioError(path, "", f"invalid YAML: a tag or value PyYAML cannot construct "
                            f"({type(exc).__name__}: {' '.join(str(exc).split())})", display=display) from None
    return data, root
