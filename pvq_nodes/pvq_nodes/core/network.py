"""The feeder model: buses, branches and generators, powers in MW / Mvar, impedances in per unit.

Sign conventions, stated once for the whole package:

* **Load convention** for demand: ``p_load_mw`` and ``q_load_mvar`` are drawn *from* the grid; positive
  ``q_load_mvar`` is inductive (consumes vars).
* **Generator convention** for injections: ``p_mw`` and ``q_mvar`` of a generator, an inverter or the
  substation are injected *into* the grid; positive ``q_mvar`` is capacitive support (supplies vars).

Impedances are per unit on ``Network.s_base_mva`` and the bus base voltage. Imports no ROS code.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field, replace
from typing import Iterable, Mapping, Sequence

import numpy as np
import scipy.sparse as sp


class BusKind(enum.IntEnum):
    """Role of a bus in the power flow (values follow MATPOWER's bus types)."""

    PQ = 1
    PV = 2
    SLACK = 3


class NetworkError(ValueError):
    """A network that is inconsistent in itself (unknown bus, no slack, duplicate bus, ...)."""


@dataclass(frozen=True)
class Bus:
    """One bus. ``number`` is the case file's bus number, the name users address it by."""

    number: int
    name: str
    kind: BusKind
    base_kv: float
    v_pu: float = 1.0                 # initial / scheduled voltage magnitude
    angle_deg: float = 0.0            # initial voltage angle
    p_load_mw: float = 0.0            # load convention
    q_load_mvar: float = 0.0          # load convention, positive = inductive
    g_shunt_mw: float = 0.0           # shunt conductance, MW consumed at 1.0 pu
    b_shunt_mvar: float = 0.0         # shunt susceptance, Mvar injected at 1.0 pu
    v_min_pu: float = 0.95
    v_max_pu: float = 1.05


@dataclass(frozen=True)
class Branch:
    """A line (or a transformer with off-nominal ``tap_ratio``) between two buses, pi model."""

    from_bus: int
    to_bus: int
    r_pu: float
    x_pu: float
    b_pu: float = 0.0                 # total line charging susceptance
    g_pu: float = 0.0                 # total shunt conductance (a transformer's magnetising losses), half per end
    rate_mva: float = 0.0             # 0 = no rating
    tap_ratio: float = 1.0            # 1.0 for lines
    shift_deg: float = 0.0


@dataclass(frozen=True)
class Generator:
    """A source: the substation (at the slack bus) or a PV inverter (any other bus).

    ``s_rating_mva`` is the apparent-power rating used by the inverter capability constraint
    ``p^2 + q^2 <= s^2``; 0 means no such constraint (the substation).
    """

    bus: int
    p_max_mw: float
    p_min_mw: float
    q_max_mvar: float
    q_min_mvar: float
    s_rating_mva: float = 0.0
    p_mw: float = 0.0                 # scheduled real power, generator convention
    q_mvar: float = 0.0               # scheduled reactive power, generator convention


@dataclass(frozen=True)
class Network:
    """An immutable feeder. Build derived copies with :meth:`with_loads` / :meth:`with_inverters`."""

    name: str
    s_base_mva: float
    buses: tuple[Bus, ...]
    branches: tuple[Branch, ...]
    generators: tuple[Generator, ...]
    source: str = ""                  # file the network was read from, for messages
    _index: Mapping[int, int] = field(default=None, repr=False, compare=False)  # type: ignore[assignment]

    def __post_init__(self) -> None:
        index: dict[int, int] = {}
        for i, bus in enumerate(self.buses):
            if bus.number in index:
                raise NetworkError(f"{self._where()}duplicate bus {bus.number}")
            index[bus.number] = i
        object.__setattr__(self, "_index", index)
        if self.s_base_mva <= 0:
            raise NetworkError(f"{self._where()}s_base_mva must be positive, got {self.s_base_mva}")
        slacks = [b.number for b in self.buses if b.kind == BusKind.SLACK]
        if len(slacks) != 1:
            raise NetworkError(f"{self._where()}need exactly one slack bus, found {len(slacks)} {slacks}")
        for k, br in enumerate(self.branches):
            for end in (br.from_bus, br.to_bus):
                if end not in index:
                    raise NetworkError(f"{self._where()}branch {k + 1} ({br.from_bus}-{br.to_bus}) names unknown bus {end}")
            if br.r_pu == 0 and br.x_pu == 0:
                raise NetworkError(f"{self._where()}branch {k + 1} ({br.from_bus}-{br.to_bus}) has zero impedance")
            if not br.g_pu >= 0.0:
                raise NetworkError(f"{self._where()}branch {k + 1} ({br.from_bus}-{br.to_bus}) has shunt "
                                   f"conductance g_pu={br.g_pu!r}; it must be >= 0")
        seen_inv: set[int] = set()
        for gen in self.generators:
            if gen.bus not in index:
                raise NetworkError(f"{self._where()}generator names unknown bus {gen.bus}")
            if gen.bus != slacks[0]:
                if gen.bus in seen_inv:
                    raise NetworkError(f"{self._where()}more than one inverter at bus {gen.bus}")
                seen_inv.add(gen.bus)

    def _where(self) -> str:
        return f"{self.source}: " if self.source else ""

    # ----- lookups ---------------------------------------------------------------------------------
    @property
    def n_bus(self) -> int:
        return len(self.buses)

    def bus_index(self, number: int) -> int:
        """Position of bus ``number`` in :attr:`buses`; raises :class:`KeyError` naming the bus."""
        try:
            return self._index[number]
        except KeyError:
            raise KeyError(f"no bus {number} in network {self.name!r}") from None

    def has_bus(self, number: int) -> bool:
        return number in self._index

    @property
    def bus_numbers(self) -> list[int]:
        return [b.number for b in self.buses]

    @property
    def slack_bus(self) -> Bus:
        return next(b for b in self.buses if b.kind == BusKind.SLACK)

    @property
    def slack_index(self) -> int:
        return self.bus_index(self.slack_bus.number)

    @property
    def substation(self) -> Generator | None:
        """The generator at the slack bus, if the case file gives one."""
        slack = self.slack_bus.number
        return next((g for g in self.generators if g.bus == slack), None)

    @property
    def inverters(self) -> tuple[Generator, ...]:
        """Every generator not at the slack bus, in file order."""
        slack = self.slack_bus.number
        return tuple(g for g in self.generators if g.bus != slack)

    @property
    def inverter_buses(self) -> list[int]:
        return [g.bus for g in self.inverters]

    @property
    def load_buses(self) -> list[int]:
        return [b.number for b in self.buses if b.p_load_mw != 0 or b.q_load_mvar != 0]

    def p_load_mw(self) -> np.ndarray:
        return np.array([b.p_load_mw for b in self.buses], dtype=float)

    def q_load_mvar(self) -> np.ndarray:
        return np.array([b.q_load_mvar for b in self.buses], dtype=float)

    # ----- admittance ------------------------------------------------------------------------------
    def branch_admittances(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Per-branch pi-model terms ``(y_ff, y_ft, y_tf, y_tt)`` (per unit), MATPOWER's convention; the shunt
        ``g_pu + j b_pu`` is split half to each end, the from end's on the tap side (as pandapower's)."""
        r = np.array([br.r_pu for br in self.branches], dtype=float)
        x = np.array([br.x_pu for br in self.branches], dtype=float)
        y_sh = np.array([br.g_pu + 1j * br.b_pu for br in self.branches], dtype=complex)
        tap = np.array([br.tap_ratio if br.tap_ratio else 1.0 for br in self.branches], dtype=float)
        shift = np.deg2rad([br.shift_deg for br in self.branches])
        ys = 1.0 / (r + 1j * x)
        t = tap * np.exp(1j * np.asarray(shift, dtype=float))
        y_tt = ys + y_sh / 2
        y_ff = y_tt / (t * np.conj(t))
        y_ft = -ys / np.conj(t)
        y_tf = -ys / t
        return y_ff, y_ft, y_tf, y_tt

    def branch_ends(self) -> tuple[np.ndarray, np.ndarray]:
        """Bus positions (not numbers) of every branch's from and to end."""
        f = np.array([self.bus_index(br.from_bus) for br in self.branches], dtype=int)
        t = np.array([self.bus_index(br.to_bus) for br in self.branches], dtype=int)
        return f, t

    def islanded_buses(self) -> list[int]:
        """The buses no branch path joins to the slack bus (their numbers, case-file order; empty: connected)."""
        from scipy.sparse import csgraph

        f, t = self.branch_ends()
        n = self.n_bus
        graph = sp.csr_matrix((np.ones(f.size), (f, t)), shape=(n, n))
        _count, labels = csgraph.connected_components(graph, directed=False)
        return [self.buses[k].number for k in np.flatnonzero(labels != labels[self.slack_index])]

    def island_error(self) -> str:
        """``""`` for a connected network, else the sentence that names its islanded buses."""
        islanded = self.islanded_buses()
        if not islanded:
            return ""
        shown = ", ".join(str(b) for b in islanded[:10]) + (" ..." if len(islanded) > 10 else "")
        return f"{self._where()}network {self.name!r}: {len(islanded)} bus(es) not connected to the slack bus: {shown}"

    def ybus(self) -> sp.csr_matrix:
        """Bus admittance matrix (per unit), shunts included."""
        n = self.n_bus
        f, t = self.branch_ends()
        y_ff, y_ft, y_tf, y_tt = self.branch_admittances()
        ysh = np.array([b.g_shunt_mw + 1j * b.b_shunt_mvar for b in self.buses]) / self.s_base_mva
        rows = np.concatenate([f, f, t, t, np.arange(n)])
        cols = np.concatenate([f, t, f, t, np.arange(n)])
        vals = np.concatenate([y_ff, y_ft, y_tf, y_tt, ysh])
        return sp.csr_matrix((vals, (rows, cols)), shape=(n, n))

    # ----- derived copies --------------------------------------------------------------------------
    def with_loads(self, loads: Mapping[int, tuple[float, float]]) -> "Network":
        """A copy where bus ``n``'s load is replaced by ``loads[n] = (p_mw, q_mvar)`` (load convention)."""
        for number in loads:
            self.bus_index(number)
        buses = tuple(
            replace(b, p_load_mw=float(loads[b.number][0]), q_load_mvar=float(loads[b.number][1]))
            if b.number in loads else b
            for b in self.buses
        )
        return replace(self, buses=buses)

    def with_inverters(self, ratings: Mapping[int, float] | Iterable[tuple[int, float]],
                       replace_existing: bool = True) -> "Network":
        """A copy with an inverter of ``s_rating_mva`` at each given bus (Q limits +-S, P limits 0..S).

        With ``replace_existing`` every inverter already in the network is dropped first.
        """
        items = list(ratings.items()) if isinstance(ratings, Mapping) else list(ratings)
        slack = self.slack_bus.number
        kept = [g for g in self.generators if g.bus == slack or not replace_existing]
        for number, s_mva in items:
            self.bus_index(number)
            if number == slack:
                raise NetworkError(f"cannot place an inverter at the slack bus {number}")
            if s_mva <= 0:
                raise NetworkError(f"inverter rating at bus {number} must be positive, got {s_mva}")
            kept = [g for g in kept if g.bus != number]
            kept.append(Generator(bus=number, p_max_mw=s_mva, p_min_mw=0.0, q_max_mvar=s_mva,
                                  q_min_mvar=-s_mva, s_rating_mva=s_mva))
        return replace(self, generators=tuple(kept))

    def with_name(self, name: str) -> "Network":
        return replace(self, name=name)


def radial_feeder(n_bus: int, *, inverter_share: float = 0.1, s_inverter_mva: float | None = None,
                  base_kv: float = 12.47, s_base_mva: float = 1.0, seed: int = 0,
                  r_ohm: Sequence[float] | None = None, x_over_r: float = 0.8,
                  p_load_mw: Sequence[float] | None = None, power_factor: float = 0.95) -> Network:
    """A synthetic radial feeder of ``n_bus`` buses (bus 1 the substation), reproducible from ``seed``.

    Each new bus hangs off a random earlier bus, biased towards the most recent ones so that the feeder
    has long trunks and short laterals (depth about ``n_bus / 2``). Every bus but the substation carries a
    load; ``inverter_share`` of them carry an inverter of ``s_inverter_mva``.

    Defaults scale with size so that every feeder is feasible within 0.95-1.05 pu: up to 50 buses the
    branch resistance is drawn from 0.05-0.3 ohm, the load from 0.005-0.05 MW and inverters are 0.5 MVA;
    beyond 50 buses all three are multiplied by ``50 / n_bus``. The voltage drop grows with total load
    times trunk resistance (both proportional to ``n_bus``), so it stays at about 2 % (1,000 and 5,000
    buses: lowest voltage about 0.98 pu at a 1.0 pu substation) and the inverter capacity stays about 1.8
    times the load. Explicit ``r_ohm`` / ``p_load_mw`` / ``s_inverter_mva`` are used as given.
    """
    if n_bus < 2:
        raise NetworkError(f"a radial feeder needs at least 2 buses, got {n_bus}")
    scale = min(1.0, 50.0 / n_bus)
    if r_ohm is None:
        r_ohm = (0.05 * scale, 0.3 * scale)
    if p_load_mw is None:
        p_load_mw = (0.005 * scale, 0.05 * scale)
    if s_inverter_mva is None:
        s_inverter_mva = 0.5 * scale
    rng = np.random.default_rng(seed)
    z_base_ohm = base_kv ** 2 / s_base_mva
    tan_phi = np.tan(np.arccos(power_factor))
    buses = [Bus(1, "Bus1", BusKind.SLACK, base_kv)]
    branches = []
    for k in range(2, n_bus + 1):
        parent = int(max(1, k - 1 - rng.geometric(0.5) + 1))
        p_mw = float(rng.uniform(*p_load_mw))
        buses.append(Bus(k, f"Bus{k}", BusKind.PQ, base_kv, p_load_mw=p_mw, q_load_mvar=p_mw * tan_phi))
        r = float(rng.uniform(*r_ohm))
        branches.append(Branch(parent, k, r / z_base_ohm, r * x_over_r / z_base_ohm))
    n_inv = max(1, int(round(inverter_share * (n_bus - 1))))
    inv_buses = sorted(int(b) for b in rng.choice(np.arange(2, n_bus + 1), size=n_inv, replace=False))
    gens = [Generator(1, 100.0, -100.0, 100.0, -100.0)]
    gens += [Generator(b, s_inverter_mva, 0.0, s_inverter_mva, -s_inverter_mva, s_inverter_mva)
             for b in inv_buses]
    return Network(f"radial{n_bus}", s_base_mva, tuple(buses), tuple(branches), tuple(gens),
                   source=f"radial_feeder(n_bus={n_bus}, seed={seed})")
