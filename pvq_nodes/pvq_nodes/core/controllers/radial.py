"""A radial feeder as a tree rooted at the slack bus, for the controllers that model it as one (LinDistFlow and
the distributed agents): each bus's parent and the branch to it, the buses in breadth-first order and which tree
branches lead to each bus. Refuses what they cannot model: a meshed or disconnected network, a transformer.
No ROS.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np

from ..controller import ControllerError
from ..network import Network

__all__ = ["RadialTree", "loss_minimising_w0", "shunt_conductance_pu"]


@dataclass(frozen=True)
class RadialTree:
    """The tree of a radial network of lines (bus *indices*, not numbers).

    :ivar root: the slack bus' index.
    :ivar parent: ``{bus: (parent bus, branch index)}``, ``(-1, -1)`` for the root.
    :ivar order: every bus, breadth first from the root.
    :ivar into: the non-root buses in ``order``; tree branch ``j`` is the branch into ``into[j]``.
    :ivar path: ``path[k, j] = 1`` when tree branch ``j`` leads to bus ``k`` (from the root).
    :ivar r_pu: / :ivar x_pu: each tree branch's resistance and reactance.
    """

    root: int
    parent: dict[int, tuple[int, int]]
    order: tuple[int, ...]
    into: tuple[int, ...]
    path: np.ndarray
    r_pu: np.ndarray
    x_pu: np.ndarray

    @classmethod
    def of(cls, network: Network, who: str) -> "RadialTree":
        """:raises ControllerError: (naming ``who``) a transformer, a mesh or a bus the slack does not reach."""
        n = network.n_bus
        root = network.slack_index
        neighbours: dict[int, list[tuple[int, int]]] = {i: [] for i in range(n)}
        for k, br in enumerate(network.branches):
            if br.tap_ratio not in (0.0, 1.0) or br.shift_deg:
                raise ControllerError(f"{who}: branch {br.from_bus}-{br.to_bus} is a transformer (tap "
                                      f"{br.tap_ratio:g}, shift {br.shift_deg:g}); only lines are modelled")
            f, t = network.bus_index(br.from_bus), network.bus_index(br.to_bus)
            neighbours[f].append((t, k))
            neighbours[t].append((f, k))
        if len(network.branches) != n - 1:
            raise ControllerError(f"{who} needs a radial network: {n} buses need {n - 1} branches, "
                                  f"{network.name} has {len(network.branches)}")
        parent: dict[int, tuple[int, int]] = {root: (-1, -1)}
        order = [root]
        queue = deque([root])
        while queue:
            i = queue.popleft()
            for j, k in neighbours[i]:
                if j not in parent:
                    parent[j] = (i, k)
                    order.append(j)
                    queue.append(j)
        if len(parent) != n:
            raise ControllerError(f"{who} needs a connected radial network: {n - len(parent)} bus(es) of "
                                  f"{network.name} are not reached from the slack bus")
        into = [b for b in order if b != root]
        branch_of = {bus: j for j, bus in enumerate(into)}
        path = np.zeros((n, len(into)))
        for bus in into:
            up = bus
            while up != root:
                path[bus, branch_of[up]] = 1.0
                up = parent[up][0]
        r = np.array([network.branches[parent[b][1]].r_pu for b in into])
        x = np.array([network.branches[parent[b][1]].x_pu for b in into])
        return cls(root, parent, tuple(order), tuple(into), path, r, x)


def shunt_conductance_pu(network: Network) -> float:
    """The feeder's shunt conductance, per unit: every branch's ``g_pu`` (a transformer's magnetising losses) and
    every bus's ``g_shunt_mw``. Its losses, ``G w`` at squared voltage ``w``, grow with the voltage, where the
    series losses fall with it."""
    return (sum(float(br.g_pu) for br in network.branches)
            + sum(float(b.g_shunt_mw) for b in network.buses) / float(network.s_base_mva))


def loss_minimising_w0(series_losses_pu: float, shunt_g_pu: float, low: float, high: float) -> float:
    """The squared substation voltage in ``[low, high]`` that minimises ``L / w0 + G w0`` (series losses ``L``
    at 1 pu falling with the voltage, shunt losses rising with it): ``sqrt(L / G)`` clipped, ``high`` without
    shunt conductance; ``high`` wins where the band is empty."""
    if shunt_g_pu <= 0.0:
        return high
    best = (max(series_losses_pu, 0.0) / shunt_g_pu) ** 0.5
    return min(high, max(low, best))
