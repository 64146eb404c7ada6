"""What a pvq node process is, seen from both sides: the launcher that starts it and the process itself.

Stdlib only, below :mod:`pvq_nodes.ros` and :mod:`pvq_nodes.launch`, which both import it.
"""
