"""The distributed controller: one agent per plant, no central solver; the agents exchange messages each round.

Every agent knows the feeder model (the case file) and, at each dispatch, its own plant's real power, the loads
of its *area* (the buses nearer to its plant than to any other, by hops; a monitored load as measured, the
others at their case-file values) and what its peers last told it. Together they minimise the feeder's losses
in the LinDistFlow approximation at 1 pu, ``L(q) = sum_b r_b (P_b^2 + Q_b^2)`` with ``Q_b`` the sum of the net
reactive withdrawals ``n_k`` (load, minus plant Q, minus shunt) of the buses branch ``b`` feeds, by projected
gradient rounds with Nesterov's momentum: in round ``r`` each agent sends its area's ``n`` (its plant at its
extrapolated point ``y``), and from everyone's takes

    g_i = dL/dq_i = -2 sum_k R_ik n_k       (R_ik: the resistance of the substation's path shared by i and k)
    q_i <- clip(y_i - g_i / (lambda 2 R_ii), -q_max_i, q_max_i),   y_i <- q_i + (r - 1) / (r + 2) (q_i - q_i_before)

``lambda``: the largest eigenvalue of ``R`` over the plants scaled by its diagonal, the same number for every
agent (from the model). The fixed
point is the LinDistFlow optimum at the substation voltage in force (nobody moves it); voltage limits are not
enforced. A peer not heard in a round counts with what it sent last. Design and figures: docs/controllers.md
("The distributed controller"). No ROS.
"""

from __future__ import annotations

import math
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Any, Mapping, Sequence

import numpy as np

from ..controller import ControllerError
from ..network import Network
from .radial import RadialTree, loss_minimising_w0, shunt_conductance_pu

__all__ = ["AgentOptions", "DistributedAgent", "DistributedModel", "RoundsResult", "SubstationAgent", "run_rounds"]


@dataclass(frozen=True)
class AgentOptions:
    """``dispatch.options`` of mode distributed.

    :ivar rounds: message rounds per dispatch (each: one message per agent to all the others).
    :ivar round_timeout_s: the longest wall time an agent waits in a round for a peer it has not heard.
    """

    rounds: int = 30
    round_timeout_s: float = 0.05

    @classmethod
    def from_mapping(cls, options: Mapping[str, Any], where: str = "dispatch.options") -> "AgentOptions":
        """:raises ControllerError: an unknown option, or a value out of range (named with ``where``)."""
        unknown = sorted(set(options) - {"rounds", "round_timeout_s"})
        if unknown:
            raise ControllerError(f"{where}: unknown option(s) {', '.join(unknown)} of the distributed controller "
                                  f"(it takes rounds, round_timeout_s)")
        rounds, timeout = options.get("rounds", cls.rounds), options.get("round_timeout_s", cls.round_timeout_s)
        if isinstance(rounds, bool) or not isinstance(rounds, int) or not 1 <= rounds <= 1000:
            raise ControllerError(f"{where}.rounds: must be a whole number in 1..1000, got {rounds!r}")
        if isinstance(timeout, bool) or not isinstance(timeout, (int, float)) or not 0.0 < float(timeout) <= 10.0:
            raise ControllerError(f"{where}.round_timeout_s: must be in (0, 10] s, got {timeout!r}")
        return cls(int(rounds), float(timeout))

    def to_dict(self) -> dict[str, Any]:
        return {"rounds": self.rounds, "round_timeout_s": self.round_timeout_s}


@dataclass(frozen=True)
class DistributedModel:
    """What every agent knows of the feeder (the same for all): the areas, the shared path resistances and the
    step size.

    :ivar plants: the plant buses (numbers), in the network's inverter order.
    :ivar area: ``{plant bus: the bus numbers of its area}`` (every bus is in exactly one).
    :ivar r_shared_pu: ``{plant bus: R_i.}``, the resistance shared with each bus (index order), pu.
    :ivar lipschitz_pu: the largest eigenvalue of the losses' Hessian over the plants' Q scaled by its diagonal.
    :ivar q_const_mvar: each bus's case-file load Q minus its shunt's (index order), Mvar.
    :ivar tree: the feeder's tree.
    """

    network: Network
    plants: tuple[int, ...]
    area: Mapping[int, tuple[int, ...]]
    r_shared_pu: Mapping[int, np.ndarray]
    lipschitz_pu: float
    q_const_mvar: np.ndarray
    tree: RadialTree

    @classmethod
    def of(cls, network: Network) -> "DistributedModel":
        """:raises ControllerError: a network without plants, or one the tree cannot model."""
        plants = tuple(g.bus for g in network.inverters)
        if not plants:
            raise ControllerError(f"the distributed controller needs plants; {network.name} has none")
        tree = RadialTree.of(network, "the distributed controller")
        n = network.n_bus
        # resistance from the root to each bus, and the shared part of two buses' paths: the cumulative
        # resistance at the deepest bus on both (walk the tree: below a bus off i's path the value is inherited)
        r_root = np.zeros(n)
        children: dict[int, list[int]] = {i: [] for i in range(n)}
        for j, bus in enumerate(tree.into):
            up = tree.parent[bus][0]
            r_root[bus] = r_root[up] + tree.r_pu[j]
            children[up].append(bus)
        shared: dict[int, np.ndarray] = {}
        for bus in plants:
            i = network.bus_index(bus)
            on_path = {i}
            up = i
            while up != tree.root:
                up = tree.parent[up][0]
                on_path.add(up)
            row = np.zeros(n)
            for k in tree.order[1:]:
                row[k] = r_root[k] if k in on_path else row[tree.parent[k][0]]
            shared[bus] = row
        idx = [network.bus_index(b) for b in plants]
        r_pp = np.array([[shared[a][j] for j in idx] for a in plants])
        # the Hessian 2 R_pp scaled by its diagonal (each agent's own curvature): its largest eigenvalue
        scale = 1.0 / np.sqrt(np.maximum(np.diag(r_pp), 1e-12))
        lipschitz = float(np.max(np.linalg.eigvalsh(r_pp * scale[:, None] * scale[None, :])))
        area = _areas(network, tree, plants, children)
        q_const = network.q_load_mvar() - np.array([b.b_shunt_mvar for b in network.buses])
        return cls(network, plants, area, shared, max(lipschitz, 1e-12), q_const, tree)

    def area_of(self, bus: int) -> int:
        """The plant whose area holds ``bus``."""
        for plant, buses in self.area.items():
            if bus in buses:
                return plant
        raise KeyError(f"bus {bus} is in no area")


def _areas(network: Network, tree: RadialTree, plants: Sequence[int],
           children: Mapping[int, list[int]]) -> dict[int, tuple[int, ...]]:
    """Each bus goes to the plant fewest hops away (ties: the lower plant bus), by a breadth-first walk from all
    plants at once over the tree's edges."""
    n = network.n_bus
    neighbours: dict[int, list[int]] = {i: list(children[i]) for i in range(n)}
    for bus in tree.into:
        neighbours[bus].append(tree.parent[bus][0])
    owner = [-1] * n
    queue: deque[int] = deque()
    for bus in sorted(plants):
        i = network.bus_index(bus)
        owner[i] = bus
        queue.append(i)
    while queue:
        i = queue.popleft()
        for j in sorted(neighbours[i]):
            if owner[j] < 0:
                owner[j] = owner[i]
                queue.append(j)
    numbers = network.bus_numbers
    return {p: tuple(numbers[i] for i in range(n) if owner[i] == p) for p in plants}


@dataclass
class DistributedAgent:
    """One plant's agent: its state across rounds and dispatches (Mvar, generator convention for ``q``).

    Per dispatch: :meth:`begin` (the plant's capability and its area's loads), then per round :meth:`message`
    (what it sends), :meth:`hear` (each peer's message) and :meth:`step`; :attr:`q_mvar` is its command.
    """

    model: DistributedModel
    bus: int
    q_mvar: float = 0.0
    q_max_mvar: float = 0.0
    p_mw: float = 0.0                            # the plant's real power this dispatch
    compute_s: float = 0.0                       # the last dispatch's time in begin/message/step, s
    _y_mvar: float = 0.0
    _prev_mvar: float = 0.0
    _round: int = 0
    _own_area: dict[int, float] = field(default_factory=dict)          # bus -> load Q minus shunt, Mvar
    _own_p: dict[int, float] = field(default_factory=dict)             # bus -> load P (plant's P off), MW
    _heard: dict[int, dict[int, float]] = field(default_factory=dict)  # peer -> its area's net Q, Mvar

    def __post_init__(self) -> None:
        if self.bus not in self.model.plants:
            raise ControllerError(f"bus {self.bus} is not a plant of {self.model.network.name} "
                                  f"(plants: {list(self.model.plants)})")
        net = self.model.network
        self._row = self.model.r_shared_pu[self.bus]
        self._index = {b: net.bus_index(b) for b in net.bus_numbers}
        self._base = float(net.s_base_mva)
        self._own_area = {b: float(self.model.q_const_mvar[self._index[b]]) for b in self.model.area[self.bus]}
        self._case_p = net.p_load_mw()
        self._own_p = {b: float(self._case_p[self._index[b]]) for b in self.model.area[self.bus]}
        # before a peer is heard: its area at its case-file loads, its plant at 0
        for peer in self.model.plants:
            if peer != self.bus:
                self._heard[peer] = {b: float(self.model.q_const_mvar[self._index[b]])
                                     for b in self.model.area[peer]}
        # a gradient step in the metric of the Hessian's diagonal, 2 R_ii
        self._step_pu = 1.0 / (self.model.lipschitz_pu * 2.0 * max(self._row[self._index[self.bus]], 1e-12))

    def begin(self, q_max_mvar: float, area_loads: Mapping[int, tuple[float, float]], p_mw: float = 0.0) -> None:
        """A new dispatch: the plant's capability and real power now, and the monitored loads of the area
        (bus -> load P, Q).

        :raises ControllerError: a load bus outside this agent's area.
        """
        started = time.perf_counter()
        self.q_max_mvar = max(0.0, float(q_max_mvar))
        for bus, (p, q) in area_loads.items():
            if bus not in self._own_area:
                raise ControllerError(f"agent of bus {self.bus}: load bus {bus} is not in its area")
            idx = self._index[bus]
            shunt = float(self.model.network.buses[idx].b_shunt_mvar)
            self._own_area[bus] = float(q) - shunt
            self._own_p[bus] = float(p)
        self.p_mw = float(p_mw)
        self.q_mvar = _clip(self.q_mvar, self.q_max_mvar)
        self._y_mvar = self._prev_mvar = self.q_mvar
        self._round = 0
        self.compute_s = time.perf_counter() - started

    def message(self) -> dict[int, float]:
        """This round's message: the area's net reactive withdrawal per bus, the plant at its extrapolated Q."""
        net = dict(self._own_area)
        net[self.bus] = net.get(self.bus, 0.0) - self._y_mvar
        return net

    def net_p_mw(self) -> dict[int, float]:
        """The area's net real withdrawal per bus (the plant's P off its bus), for the substation's agent."""
        net = dict(self._own_p)
        net[self.bus] = net.get(self.bus, 0.0) - self.p_mw
        return net

    def hear(self, peer: int, net_q_mvar: Mapping[int, float]) -> None:
        """A peer's message (a peer or bus unknown to the model is refused).

        :raises ControllerError: ``peer`` not another plant, or a bus outside its area."""
        if peer == self.bus or peer not in self._heard:
            raise ControllerError(f"agent of bus {self.bus}: no peer at bus {peer}")
        area = self._heard[peer]
        stray = [b for b in net_q_mvar if b not in area]
        if stray:
            raise ControllerError(f"agent of bus {self.bus}: peer {peer} sent buses {stray} outside its area")
        area.update({int(b): float(q) for b, q in net_q_mvar.items()})

    def gradient_pu(self) -> float:
        """dL/dq of this plant at what the agent knows now (its own plant at ``y``), per unit."""
        total = 0.0
        for bus, q in self.message().items():
            total += self._row[self._index[bus]] * q
        for area in self._heard.values():
            for bus, q in area.items():
                total += self._row[self._index[bus]] * q
        return -2.0 * total / self._base

    def step(self) -> float:
        """One projected-gradient round with momentum; returns the new ``q_mvar``."""
        started = time.perf_counter()
        self._round += 1
        target_pu = self._y_mvar / self._base - self._step_pu * self.gradient_pu()
        new = float(_clip(target_pu * self._base, self.q_max_mvar))
        beta = (self._round - 1) / (self._round + 2)
        self._prev_mvar, self.q_mvar = self.q_mvar, new
        self._y_mvar = new + beta * (new - self._prev_mvar)
        self.compute_s += time.perf_counter() - started
        return new


    def finish(self) -> dict[int, float]:
        """The dispatch is over: the plant goes to ``q_mvar``; returns the message that says so."""
        self._y_mvar = self.q_mvar
        return self.message()


class SubstationAgent:
    """The substation's agent: from the plants' last messages of a dispatch (their areas' net P and Q, each
    plant at its command) it sets the substation voltage where the losses are least,
    :func:`~pvq_nodes.core.controllers.radial.loss_minimising_w0` of the series losses (falling with the voltage)
    and the shunt conductance's (a transformer's magnetising losses, rising with it), within the band every bus
    keeps by LinDistFlow's voltage drops (``w_k - w0 = -2 sum over k's path of r P + x Q``): the band's top
    without shunt conductance. It sends no messages."""

    def __init__(self, model: DistributedModel) -> None:
        net, tree = model.network, model.tree
        self.model = model
        self._index = {b: net.bus_index(b) for b in net.bus_numbers}
        self._base = float(net.s_base_mva)
        self._net_q = model.q_const_mvar.astype(float).copy()          # before a plant is heard: case loads
        self._net_p = net.p_load_mw().astype(float).copy()
        self._feeds, self._path, self._r, self._x = tree.path.T, tree.path, tree.r_pu, tree.x_pu
        self._v_max = np.array([b.v_max_pu for b in net.buses])
        self._v_min = np.array([b.v_min_pu for b in net.buses])
        self._shunt_g_pu = shunt_conductance_pu(net)
        self._root = tree.root
        self._v_min_root = float(net.buses[tree.root].v_min_pu)
        self.heard: set[int] = set()

    def hear(self, peer: int, net_q_mvar: Mapping[int, float], net_p_mw: Mapping[int, float]) -> None:
        """A plant agent's message (its area's net Q and P).

        :raises ControllerError: a peer that is no plant, or a bus outside its area."""
        area = self.model.area.get(peer)
        if area is None:
            raise ControllerError(f"substation agent: no plant at bus {peer}")
        stray = [b for b in (*net_q_mvar, *net_p_mw) if b not in area]
        if stray:
            raise ControllerError(f"substation agent: plant {peer} sent buses {sorted(set(stray))} outside its area")
        for bus, q in net_q_mvar.items():
            self._net_q[self._index[bus]] = float(q)
        for bus, p in net_p_mw.items():
            self._net_p[self._index[bus]] = float(p)
        self.heard.add(peer)

    def v_setpoint_pu(self) -> float:
        p_flow = self._feeds @ (self._net_p / self._base)
        q_flow = self._feeds @ (self._net_q / self._base)
        drop = -2.0 * self._path @ (self._r * p_flow + self._x * q_flow)        # w_k - w0
        rows = np.arange(len(drop)) != self._root
        high = min(float(self._v_max[self._root]) ** 2, float(np.min(self._v_max[rows] ** 2 - drop[rows])))
        low = max(self._v_min_root ** 2, float(np.max(self._v_min[rows] ** 2 - drop[rows])))
        series_pu = float(np.sum(self._r * (p_flow ** 2 + q_flow ** 2)))
        w0 = loss_minimising_w0(series_pu, self._shunt_g_pu, low, high)
        return math.sqrt(max(w0, self._v_min_root ** 2))


def _clip(q: float, q_max: float) -> float:
    return min(q_max, max(-q_max, q)) if math.isfinite(q) else 0.0


@dataclass(frozen=True)
class RoundsResult:
    """The agents' commands after a dispatch of :func:`run_rounds`, the change per round and the compute."""

    q_mvar: dict[int, float]
    v_substation_pu: float | None
    max_change_mvar: tuple[float, ...]
    compute_s: dict[int, float]
    messages: int


def run_rounds(agents: Sequence[DistributedAgent], q_max_mvar: Mapping[int, float],
               loads: Mapping[int, tuple[float, float]], rounds: int, *, p_mw: Mapping[int, float] | None = None,
               substation: SubstationAgent | None = None, heard: Any = None) -> RoundsResult:
    """One dispatch of every agent in this process (loads: bus -> P, Q; ``p_mw``: each plant's real power),
    each message delivered at once, or as ``heard(round, sender, receiver)`` says (False = lost), and the
    substation's setpoint from the last messages when ``substation`` is given; for tests and benchmarks of the
    algorithm without DDS."""
    for agent in agents:
        area = set(agent.model.area[agent.bus])
        agent.begin(q_max_mvar[agent.bus], {b: v for b, v in loads.items() if b in area},
                    (p_mw or {}).get(agent.bus, 0.0))
    changes, messages = [], 0
    for r in range(rounds):
        sent = {a.bus: a.message() for a in agents}
        for receiver in agents:
            for sender, msg in sent.items():
                if sender != receiver.bus and (heard is None or heard(r, sender, receiver.bus)):
                    receiver.hear(sender, msg)
                messages += sender != receiver.bus
        before = {a.bus: a.q_mvar for a in agents}
        for agent in agents:
            agent.step()
        changes.append(max(abs(a.q_mvar - before[a.bus]) for a in agents))
    v_pu = None
    for agent in agents:
        last = agent.finish()
        if substation is not None:
            substation.hear(agent.bus, last, agent.net_p_mw())
            messages += 1
    if substation is not None:
        v_pu = substation.v_setpoint_pu()
    return RoundsResult({a.bus: a.q_mvar for a in agents}, v_pu, tuple(changes),
                        {a.bus: a.compute_s for a in agents}, messages)
