"""substation_agent_node: the substation's agent of the distributed controller (``agent_substation``): it hears
every plant agent's last message of a dispatch and sets the substation voltage (the node's class is in
:mod:`pvq_nodes.nodes.distributed_agent_node`; docs/controllers.md, "The distributed controller").
"""

from __future__ import annotations

import sys

from pvq_nodes.nodes.distributed_agent_node import SubstationAgentNode
from pvq_nodes.ros.node_main import run_node


def main(args: list[str] | None = None) -> int:
    return run_node(SubstationAgentNode, args)


if __name__ == "__main__":
    sys.exit(main())
