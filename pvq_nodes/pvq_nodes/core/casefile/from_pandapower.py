"""pandapower networks as pvq cases: pandapower reads and converts, pvq's own solvers run the grid.

:func:`import_pandapower` takes a pandapower net (or the JSON file ``pandapower.to_json`` wrote) and returns a
:class:`PandapowerCase`: the :class:`~pvq_nodes.core.network.Network` built from pandapower's own PYPOWER
conversion (``to_ppc``: bus-bus switches merged, open switches opened, transformers with their tap ratio, phase
shift and magnetising branch, line charging, shunts) and where each load and static generator went. Buses are
numbered 1..n in pandapower's internal order and named as in the net; the external grid is the slack at its
``vm_pu``. Loads (and storage, as loads) are summed per bus; PV generators (:func:`is_pv_type`) become one
inverter per bus rated at their summed ``sn_mva``; other static generators are fixed injections subtracted
from their bus's load. What pvq cannot model raises :class:`CaseFileError` naming the table. Needs pandapower.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Collection, Mapping

from ..network import Branch, Bus, BusKind, Generator, Network, NetworkError
from .errors import CaseFileError

__all__ = ["PandapowerCase", "import_pandapower", "is_pv_type", "read_pandapower_json"]

#: Element tables with in-service rows pvq has no model for (the import refuses them, naming the table).
UNSUPPORTED_TABLES = ("gen", "ward", "xward", "motor", "asymmetric_load", "asymmetric_sgen", "dcline", "svc",
                      "tcsc", "ssc", "vsc", "load_dc", "source_dc")

#: SimBench's LV-aggregated renewables on MV buses: rooftop PV in the SimBench data set.
SIMBENCH_LV_RES = "lv_RES"

_DEFAULT_BUS = Bus(0, "", BusKind.PQ, 0.0)


def is_pv_type(sgen_type: object) -> bool:
    """True for a static generator that is a PV plant: its ``type`` contains ``PV`` (any case; SimBench's
    ``PV_MV``, ``PV_LV``...) or is SimBench's LV-aggregated ``lv_RES``."""
    text = "" if sgen_type is None or (isinstance(sgen_type, float) and math.isnan(sgen_type)) else str(sgen_type)
    return "pv" in text.lower() or text == SIMBENCH_LV_RES


@dataclass(frozen=True)
class PandapowerCase:
    """A converted net. Element lists hold pandapower row indices (``net.load.index`` etc.).

    :ivar network: the pvq network; bus loads are each bus's loads + storage - fixed injections, at the net's
        ``p_mw``/``q_mvar`` times ``scaling``.
    :ivar bus_number: pandapower bus index -> pvq bus number (merged buses share one; isolated buses absent).
    :ivar loads: pvq bus -> the loads at it. ``storage``, ``pv`` and ``fixed`` likewise (``pv``: the static
        generators that make the bus's inverter, ``fixed``: the other static generators).
    :ivar notes: what the conversion changed or left out, one line each (dropped phase shifts, elements on
        isolated buses).
    :ivar angle_offset_deg: pvq bus -> pandapower's voltage angle minus pvq's, degrees (where shifts were dropped).
    """

    network: Network
    bus_number: Mapping[int, int]
    loads: Mapping[int, tuple[int, ...]] = field(default_factory=dict)
    storage: Mapping[int, tuple[int, ...]] = field(default_factory=dict)
    pv: Mapping[int, tuple[int, ...]] = field(default_factory=dict)
    fixed: Mapping[int, tuple[int, ...]] = field(default_factory=dict)
    notes: tuple[str, ...] = ()
    angle_offset_deg: Mapping[int, float] = field(default_factory=dict)


def read_pandapower_json(path: str | os.PathLike[str]) -> Any:
    """The pandapower net in a JSON file written by ``pandapower.to_json``.

    :raises CaseFileError: no such file, or pandapower cannot read it (its message).
    """
    import pandapower

    file = Path(os.fspath(path))
    if not file.is_file():
        raise CaseFileError("no such file (expected a pandapower net saved with pandapower.to_json)", file)
    try:
        net = pandapower.from_json(str(file))
    except Exception as exc:            # pandapower raises anything from JSONDecodeError to KeyError
        raise CaseFileError(f"pandapower cannot read it as a net: {type(exc).__name__}: {exc}", file) from None
    if not hasattr(net, "bus") or len(net.bus) == 0:
        raise CaseFileError("the file holds no pandapower net with buses", file)
    return net


def _in_service(table: Any) -> Any:
    return table[table["in_service"].astype(bool)] if "in_service" in table else table


def _check_supported(net: Any, source: Path | None) -> None:
    for name in UNSUPPORTED_TABLES:
        table = net[name] if name in net else None
        if table is not None and len(_in_service(table)):
            raise CaseFileError(f"net.{name} has {len(_in_service(table))} element(s) in service, which pvq "
                                f"cannot model; take them out of service or replace them (e.g. a gen by an "
                                f"sgen)", source, None, f"net.{name}")
    ext = _in_service(net.ext_grid)
    if len(ext) != 1:
        raise CaseFileError(f"net.ext_grid has {len(ext)} element(s) in service; pvq needs exactly one (the "
                            f"substation)", source, None, "net.ext_grid")


def _group(table: Any, bus_number: Mapping[int, int], what: str, notes: list[str]) -> dict[int, tuple[int, ...]]:
    groups: dict[int, list[int]] = {}
    for idx, bus in zip(table.index, table["bus"]):
        number = bus_number.get(int(bus))
        if number is None:
            notes.append(f"{what} {idx} at pandapower bus {int(bus)} is on an isolated bus: left out")
            continue
        groups.setdefault(number, []).append(int(idx))
    return {number: tuple(rows) for number, rows in groups.items()}


def _scaled(table: Any, rows: tuple[int, ...], column: str) -> float:
    scaling = table["scaling"] if "scaling" in table else None
    total = 0.0
    for row in rows:
        value = float(table.at[row, column])
        total += value * (float(scaling.at[row]) if scaling is not None else 1.0)
    return total


def _rating(sgens: Any, row: int) -> float:
    """An sgen's apparent-power rating: ``sn_mva``, or ``|p_mw|`` when that is missing."""
    sn = float(sgens.at[row, "sn_mva"]) if "sn_mva" in sgens else math.nan
    return sn if math.isfinite(sn) and sn > 0 else abs(_scaled(sgens, (row,), "p_mw"))


def _without_phase_shifts(branches: list[Branch], slack: int, notes: list[str],
                          source: Path | None) -> tuple[list[Branch], dict[int, float]]:
    """The branches with every phase shift set to 0, and each bus's angle offset (degrees, pandapower's angle
    minus pvq's), when no loop of the network closes through a net shift (a radial grid, or parallel
    transformers of one vector group): then only the angle reference of the buses behind a transformer moves,
    and voltage magnitudes, flows and losses are unchanged. pvq's OPF bounds every angle within 50 degrees of
    the substation's, which a 150-degree vector group would break.

    :raises CaseFileError: a loop with a net phase shift (a phase-shifting transformer in a mesh).
    """
    if not any(br.shift_deg for br in branches):
        return branches, {}
    adjacent: dict[int, list[tuple[int, float]]] = {}
    for br in branches:
        adjacent.setdefault(br.from_bus, []).append((br.to_bus, -br.shift_deg))
        adjacent.setdefault(br.to_bus, []).append((br.from_bus, br.shift_deg))
    offset = {slack: 0.0}
    stack = [slack]
    while stack:
        bus = stack.pop()
        for other, delta in adjacent.get(bus, ()):
            if other not in offset:
                offset[other] = offset[bus] + delta
                stack.append(other)
    for k, br in enumerate(branches):
        if br.from_bus in offset and br.to_bus in offset:
            mismatch = (offset[br.to_bus] - offset[br.from_bus] + br.shift_deg + 180.0) % 360.0 - 180.0
            if abs(mismatch) > 1e-9:
                raise CaseFileError(f"branch {k + 1} ({br.from_bus}-{br.to_bus}) closes a loop with a net phase shift "
                                    f"of {mismatch:g} degrees, which pvq cannot model", source, None, "shift_degree")
    shifts = sorted({br.shift_deg for br in branches if br.shift_deg})
    notes.append(f"transformer phase shift(s) {', '.join(f'{d:g}' for d in shifts)} degrees dropped: no loop closes "
                 f"through them, so only the angles of the buses behind them move (magnitudes, flows, losses equal)")
    return [replace(br, shift_deg=0.0) for br in branches], offset


def _limit(values: list[float], default: float, pick: Any) -> float:
    finite = [v for v in values if math.isfinite(v)]
    return float(pick(finite)) if finite else default


def import_pandapower(net_or_path: Any, *, name: str | None = None,
                      plant_buses: Collection[int] | None = None) -> PandapowerCase:
    """Convert a pandapower net (or a ``to_json`` file) into a pvq case (see the module docstring).

    The net is not changed (pandapower's converter works on a copy). ``plant_buses`` (pvq bus numbers; None =
    every bus with PV): the PV generators of the buses not in it stay fixed injections, their bus no inverter.

    :raises CaseFileError: an element pvq cannot model, not exactly one external grid, a conversion that
        pandapower refuses, or a result that is not a valid network; the message names the table or element.
    """
    import copy

    import numpy as np
    from pandapower.converter.pypower.to_ppc import to_ppc

    source: Path | None = None
    if isinstance(net_or_path, (str, os.PathLike)):
        source = Path(os.fspath(net_or_path))
        net = read_pandapower_json(source)
    else:
        net = copy.deepcopy(net_or_path)
    _check_supported(net, source)
    try:
        limits = "max_vm_pu" in net.bus and "min_vm_pu" in net.bus
        ppc = to_ppc(net, init="flat", calculate_voltage_angles=True, trafo_model="t",
                     take_slack_vm_limits=not limits)
    except Exception as exc:            # pandapower's own checks (unknown bus, bad std_type, ...)
        raise CaseFileError(f"pandapower cannot convert the net: {type(exc).__name__}: {exc}", source) from None
    for extra in ("branch_r_asym", "branch_x_asym", "branch_g_asym", "branch_b_asym"):
        if extra in ppc:
            raise CaseFileError(f"the net has asymmetric branch terms ({extra}), which pvq's pi model cannot hold",
                                source, None, extra)
    bus_rows, branch_rows = ppc["bus"], ppc["branch"]
    n_bus = len(bus_rows)
    branch_g = np.asarray(ppc.get("branch_g", np.zeros(len(branch_rows))), dtype=float)
    if branch_g.shape != (len(branch_rows),):
        raise CaseFileError(f"pandapower's branch conductances ({branch_g.size}) do not match its {len(branch_rows)}"
                            f" branches (out-of-service branches?); drop out-of-service elements first", source)

    lookup = np.asarray(net._pd2ppc_lookups["bus"])   # pandapower's only record of where each bus went
    bus_number: dict[int, int] = {}
    members: dict[int, list[int]] = {}
    for pd_bus in net.bus.index:
        k = int(lookup[int(pd_bus)]) if int(pd_bus) < lookup.size else -1
        if 0 <= k < n_bus:
            bus_number[int(pd_bus)] = k + 1
            members.setdefault(k + 1, []).append(int(pd_bus))

    notes: list[str] = []
    loads = _group(_in_service(net.load), bus_number, "load", notes)
    storage = _group(_in_service(net.storage), bus_number, "storage", notes) if "storage" in net else {}
    sgens = _in_service(net.sgen)
    pv_mask = np.array([is_pv_type(t) for t in sgens["type"]] if "type" in sgens else [], dtype=bool)
    pv_rows = sgens.loc[pv_mask] if pv_mask.size else sgens.iloc[0:0]
    fixed_rows = sgens.drop(index=pv_rows.index)
    pv = _group(pv_rows, bus_number, "sgen", notes)
    fixed = _group(fixed_rows, bus_number, "sgen", notes)

    slack_pd = int(_in_service(net.ext_grid)["bus"].iloc[0])
    slack = bus_number[slack_pd]
    vm_slack = float(_in_service(net.ext_grid)["vm_pu"].iloc[0])
    ratings: dict[int, float] = {}
    for number in sorted(pv):
        rows = pv[number]
        s_mva = sum(_rating(sgens, r) for r in rows)
        if number == slack or s_mva <= 0:
            notes.append(f"sgen {', '.join(map(str, rows))} at bus {number}: "
                         f"{'the slack bus' if number == slack else 'no rating'}; kept as a fixed injection")
            fixed[number] = fixed.get(number, ()) + rows
        elif plant_buses is not None and number not in plant_buses:
            fixed[number] = fixed.get(number, ()) + rows           # not chosen as a plant
        else:
            ratings[number] = s_mva
    pv = {number: rows for number, rows in pv.items() if number in ratings}
    buses = []
    for k in range(n_bus):
        number = k + 1
        pd_buses = members.get(number, [])
        names = [str(net.bus.at[b, "name"]) for b in pd_buses if isinstance(net.bus.at[b, "name"], str)]
        v_min = _limit([float(net.bus.at[b, "min_vm_pu"]) for b in pd_buses if "min_vm_pu" in net.bus],
                       _DEFAULT_BUS.v_min_pu, max)
        v_max = _limit([float(net.bus.at[b, "max_vm_pu"]) for b in pd_buses if "max_vm_pu" in net.bus],
                       _DEFAULT_BUS.v_max_pu, min)
        p_mw, q_mvar = (_scaled(net.load, loads.get(number, ()), column)
                        - _scaled(sgens, fixed.get(number, ()), column)
                        + (_scaled(net.storage, storage.get(number, ()), column) if storage else 0.0)
                        for column in ("p_mw", "q_mvar"))
        row = bus_rows[k]
        buses.append(Bus(number, names[0] if names else f"Bus{number}",
                         BusKind.SLACK if number == slack else BusKind.PQ, base_kv=float(row[9]),
                         v_pu=vm_slack if number == slack else 1.0, p_load_mw=p_mw, q_load_mvar=q_mvar,
                         g_shunt_mw=float(row[4]), b_shunt_mvar=float(row[5]), v_min_pu=v_min, v_max_pu=v_max))
    branches = []
    for row, g in zip(branch_rows, branch_g):
        if float(row[10]) <= 0:
            continue
        tap = float(row[8]) or 1.0
        branches.append(Branch(int(row[0]) + 1, int(row[1]) + 1, r_pu=float(row[2]), x_pu=float(row[3]),
                               b_pu=float(row[4]), g_pu=float(g), rate_mva=float(row[5]), tap_ratio=tap,
                               shift_deg=float(row[9])))
    branches, angle_offset_deg = _without_phase_shifts(branches, slack, notes, source)
    generators = [Generator(slack, p_max_mw=math.inf, p_min_mw=-math.inf, q_max_mvar=math.inf,
                            q_min_mvar=-math.inf)]
    for number, s_mva in ratings.items():
        p_mw = min(_scaled(sgens, pv[number], "p_mw"), s_mva)
        generators.append(Generator(number, p_max_mw=s_mva, p_min_mw=0.0, q_max_mvar=s_mva, q_min_mvar=-s_mva,
                                    s_rating_mva=s_mva, p_mw=p_mw))
    case_name = name or (source.stem if source else str(net.name or "pandapower"))
    try:
        network = Network(case_name, float(ppc["baseMVA"]), tuple(buses), tuple(branches), tuple(generators),
                          source=str(source) if source else "")
    except NetworkError as exc:
        raise CaseFileError(f"the converted net is not a valid network: {exc}", source) from None
    return PandapowerCase(network, bus_number, loads, storage, pv, fixed, tuple(notes), angle_offset_deg)
