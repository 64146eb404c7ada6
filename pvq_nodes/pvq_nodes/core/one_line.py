"""A feeder's one-line diagram: where each bus is drawn, and the flow on each branch from a voltage state.

:func:`tree_layout` places a radial feeder as a tree hanging from its substation: depth (hops from the slack
bus) downward, each bus in the leftmost free column not left of its parent, largest branch first, so that
trunks are straight lines, laterals hang beside them, a 1,000-bus feeder stays readable and no two buses share
a place. A meshed case is laid out along its breadth-first spanning tree (its other branches are drawn across);
buses out of reach of the slack sit in a row below the rest.
:func:`branch_flows` gives each branch's from- and to-end powers (MW, Mvar) and loading from bus voltages, with
the same pi model as the power flow.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np

from .network import Network

__all__ = ["BranchFlows", "branch_flows", "tree_layout"]


def _children(network: Network) -> tuple[list[list[int]], list[int]]:
    """Children lists (bus positions) of the slack-rooted breadth-first tree, and the buses it never reached."""
    n = network.n_bus
    neighbours: list[list[int]] = [[] for _ in range(n)]
    f, t = network.branch_ends()
    for a, b in zip(f.tolist(), t.tolist()):
        if a != b:
            neighbours[a].append(b)
            neighbours[b].append(a)
    root = network.slack_index
    seen = [False] * n
    seen[root] = True
    children: list[list[int]] = [[] for _ in range(n)]
    queue = deque([root])
    while queue:
        here = queue.popleft()
        for there in sorted(set(neighbours[here])):
            if not seen[there]:
                seen[there] = True
                children[here].append(there)
                queue.append(there)
    return children, [k for k in range(n) if not seen[k]]


def _largest_first(children: list[list[int]], root: int) -> None:
    """Order each bus's children by the size of their subtrees, largest first (in place)."""
    order: list[int] = []
    stack = [root]
    while stack:
        here = stack.pop()
        order.append(here)
        stack.extend(children[here])
    size = [1] * len(children)
    for here in reversed(order):                   # children before parents
        size[here] += sum(size[kid] for kid in children[here])
    for kids in children:
        kids.sort(key=lambda kid: -size[kid])


def tree_layout(network: Network) -> dict[int, tuple[float, float]]:
    """``{bus number: (x, y)}``: y minus the depth (the slack bus at 0); x the column, each bus at the leftmost
    column free at its depth that is not left of its parent, children taken largest branch first (so a feeder's
    trunk is a straight line and its laterals hang to the right of it). Buses the slack does not reach are put
    in a row at one below the deepest."""
    children, unreached = _children(network)
    _largest_first(children, network.slack_index)
    x = np.zeros(network.n_bus)
    depth = np.zeros(network.n_bus)
    next_free: dict[int, float] = {}
    stack = [network.slack_index]              # pre-order walk (iterative: deep feeders, no recursion limit)
    while stack:
        here = stack.pop()
        level = int(depth[here])
        x[here] = max(x[here], next_free.get(level, 0.0))
        next_free[level] = x[here] + 1.0
        for kid in reversed(children[here]):
            depth[kid], x[kid] = depth[here] + 1, x[here]
            stack.append(kid)
    bottom = float(depth.max()) + 1.0 if network.n_bus else 0.0
    for k, position in enumerate(unreached):
        x[position], depth[position] = float(k), bottom
    numbers = network.bus_numbers
    return {numbers[k]: (float(x[k]), -float(depth[k])) for k in range(network.n_bus)}


@dataclass(frozen=True)
class BranchFlows:
    """Per branch, in ``network.branches`` order: power entering at the from end and at the to end (MW, Mvar;
    the difference is the branch's losses) and the loading, percent of ``rate_mva`` (NaN where unrated)."""

    p_from_mw: np.ndarray
    q_from_mvar: np.ndarray
    p_to_mw: np.ndarray
    q_to_mvar: np.ndarray
    loading_pct: np.ndarray


def branch_flows(network: Network, v_pu: np.ndarray, angle_deg: np.ndarray) -> BranchFlows:
    """The flows of every branch for bus voltages ``v_pu`` / ``angle_deg`` (case-file bus order).

    :raises ValueError: the arrays do not have one value per bus."""
    v_pu, angle_deg = np.asarray(v_pu, dtype=float), np.asarray(angle_deg, dtype=float)
    if v_pu.shape != (network.n_bus,) or angle_deg.shape != (network.n_bus,):
        raise ValueError(f"branch_flows: {network.n_bus} buses in {network.name}, got {v_pu.size} voltages "
                         f"and {angle_deg.size} angles")
    v = v_pu * np.exp(1j * np.deg2rad(angle_deg))
    y_ff, y_ft, y_tf, y_tt = network.branch_admittances()
    f, t = network.branch_ends()
    s_from = v[f] * np.conj(y_ff * v[f] + y_ft * v[t]) * network.s_base_mva
    s_to = v[t] * np.conj(y_tf * v[f] + y_tt * v[t]) * network.s_base_mva
    rate = np.array([br.rate_mva for br in network.branches], dtype=float)
    with np.errstate(divide="ignore", invalid="ignore"):
        loading = np.where(rate > 0, 100.0 * np.maximum(np.abs(s_from), np.abs(s_to)) / rate, np.nan)
    return BranchFlows(s_from.real, s_from.imag, s_to.real, s_to.imag, loading)
