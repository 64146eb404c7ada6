"""Convert a :class:`pvq_nodes.core.network.Network` into a pandapower net, faithfully, for use as an oracle.

The conversion keeps every number that reaches the admittance matrix and the injections exact:

* buses keep their numbers as the pandapower bus index, ``vn_kv = base_kv``, and their voltage limits;
* a branch with ``tap_ratio == 1``, no phase shift and equal end voltages becomes a 1 km *line* with
  ``r/x_ohm_per_km = r/x_pu * Z_base`` and ``c_nf_per_km`` from the total charging ``b_pu``
  (``B = b_pu / Z_base = 2 pi f C``); any other branch (transformer tap, phase shift, different base kV)
  becomes an *impedance* element whose asymmetric pi terms reproduce MATPOWER's ``y_ff, y_ft, y_tf, y_tt``
  exactly (pandapower: ``y_ft = -1/z_ft``, ``y_tf = -1/z_tf``, ``y_ff = 1/z_ft + g_f + j b_f``, ...).
  Line index = branch position in :attr:`Network.branches`;
* bus shunts become pandapower shunts (pandapower's ``q_mvar`` is *consumed*, so ``q_mvar = -b_shunt_mvar``);
* loads (load convention, as pandapower) get index = bus number; inverters become sgens (generator
  convention) with index = bus number; the ext_grid sits at the slack bus with ``vm_pu`` and ``va_degree``.

Options for pandapower ``runopp`` (see /work/shared/oracles.md, pitfalls 2-5):

* ``controllable=True`` makes the sgens controllable with the generators' Q limits; with ``fix_p=True`` (the
  default) their P is pinned to the given value (pandapower relaxes that by 1e-10 MW, so read P back from
  ``res_sgen``), and the inverter rating ``s_rating_mva`` then caps Q at ``sqrt(S^2 - P^2)`` (pandapower's OPF
  has no apparent-power constraint for sgens, so this is how the capability circle is represented);
* ``ext_grid_controllable=True`` lets the OPF move the substation voltage within the slack bus's limits;
* ``slack_cost_per_mw`` adds a linear cost on the ext_grid's P (use a large one, e.g. 1e6, to minimise losses);
* lines get ``max_i_ka`` from ``rate_mva`` when given, else ``default_max_i_ka`` (finite: 99999 breaks PIPS).

Pandapower has no per-element sgen *apparent power* limit and no MVA branch limit for lines (it limits
current), so those are approximations only where noted above. Test code; not part of the package.
"""

from __future__ import annotations

import math
from typing import Mapping

import pandapower as pp

from pvq_nodes.core.network import Network

__all__ = ["to_pandapower", "run_pandapower_pf"]


def _check_inverter_keys(network: Network, values: Mapping[int, float] | None, name: str) -> dict[int, float]:
    inverter_buses = set(network.inverter_buses)
    out: dict[int, float] = {}
    for bus, value in (values or {}).items():
        if bus not in inverter_buses:
            raise ValueError(f"{name}: bus {bus!r} has no inverter (inverter buses: {sorted(inverter_buses)})")
        out[int(bus)] = float(value)
    return out


def to_pandapower(network: Network, *, p_inv_mw: Mapping[int, float] | None = None,
                  q_inv_mvar: Mapping[int, float] | None = None,
                  loads: Mapping[int, tuple[float, float]] | None = None,
                  v_slack_pu: float | None = None,
                  controllable: bool = False, fix_p: bool = True,
                  ext_grid_controllable: bool = False,
                  slack_cost_per_mw: float | None = None,
                  default_max_i_ka: float = 10.0,
                  f_hz: float = 60.0) -> pp.pandapowerNet:
    """A pandapower net equivalent to ``network`` with the given injections (same meaning as ``solve``).

    :param p_inv_mw: inverter P by bus number, MW, generator convention; missing inverters 0.
    :param q_inv_mvar: inverter Q by bus number, Mvar, generator convention; missing inverters 0.
    :param loads: ``{bus: (p_mw, q_mvar)}`` replacing those buses' loads, load convention.
    :param v_slack_pu: ext_grid voltage; default the slack bus's ``v_pu``.
    :param controllable: make the sgens OPF-controllable (limits from the :class:`Generator`).
    :param fix_p: with ``controllable``, pin each sgen's P to its given value and cap Q by the rating.
    :param ext_grid_controllable: let the OPF move the ext_grid voltage (pitfall 3).
    :param slack_cost_per_mw: if given, a linear cost on the ext_grid's P (pitfall 2).
    :param default_max_i_ka: line current rating where ``rate_mva`` is 0 (pitfall 5: keep it finite).
    :param f_hz: system frequency, used only to express line charging as a capacitance.
    :raises ValueError: for an inverter key that is not an inverter bus, or an unknown load bus.
    """
    p_inv = _check_inverter_keys(network, p_inv_mw, "p_inv_mw")
    q_inv = _check_inverter_keys(network, q_inv_mvar, "q_inv_mvar")
    load_values = {b.number: (b.p_load_mw, b.q_load_mvar) for b in network.buses}
    for bus, (p_mw, q_mvar) in (loads or {}).items():
        if bus not in load_values:
            raise ValueError(f"loads: no bus {bus!r} in network {network.name!r}")
        load_values[int(bus)] = (float(p_mw), float(q_mvar))

    s_base = network.s_base_mva
    net = pp.create_empty_network(name=network.name, f_hz=f_hz, sn_mva=s_base)
    slack = network.slack_bus

    # one vectorised create_* call per element type: element-by-element creation costs ~2 ms per element
    buses = network.buses
    pp.create_buses(net, len(buses), vn_kv=[b.base_kv for b in buses], index=[b.number for b in buses],
                    name=[b.name for b in buses], min_vm_pu=[b.v_min_pu for b in buses],
                    max_vm_pu=[b.v_max_pu for b in buses])
    shunt_buses = [b for b in buses if b.g_shunt_mw != 0 or b.b_shunt_mvar != 0]
    if shunt_buses:
        pp.create_shunts(net, [b.number for b in shunt_buses], q_mvar=[-b.b_shunt_mvar for b in shunt_buses],
                         p_mw=[b.g_shunt_mw for b in shunt_buses], vn_kv=[b.base_kv for b in shunt_buses],
                         name=[f"shunt{b.number}" for b in shunt_buses])

    y_ff, y_ft, y_tf, y_tt = network.branch_admittances()
    lines: dict[str, list] = {key: [] for key in ("k", "f", "t", "r", "x", "c", "i")}
    imps: dict[str, list] = {key: [] for key in ("k", "f", "t", "z_ft", "z_tf", "sh_f", "sh_t")}
    for k, br in enumerate(network.branches):
        kv_f = buses[network.bus_index(br.from_bus)].base_kv
        kv_t = buses[network.bus_index(br.to_bus)].base_kv
        if br.tap_ratio in (0.0, 1.0) and br.shift_deg == 0 and kv_f == kv_t:
            z_base_ohm = kv_f ** 2 / s_base
            b_siemens = br.b_pu / z_base_ohm
            lines["k"].append(k)
            lines["f"].append(br.from_bus)
            lines["t"].append(br.to_bus)
            lines["r"].append(br.r_pu * z_base_ohm)
            lines["x"].append(br.x_pu * z_base_ohm)
            lines["c"].append(b_siemens / (2 * math.pi * f_hz) * 1e9)
            lines["i"].append(br.rate_mva / (math.sqrt(3) * kv_f) if br.rate_mva > 0 else default_max_i_ka)
        else:
            imps["k"].append(k)
            imps["f"].append(br.from_bus)
            imps["t"].append(br.to_bus)
            imps["z_ft"].append(-1.0 / y_ft[k])
            imps["z_tf"].append(-1.0 / y_tf[k])
            imps["sh_f"].append(y_ff[k] + y_ft[k])
            imps["sh_t"].append(y_tt[k] + y_tf[k])
    if lines["k"]:
        pp.create_lines_from_parameters(
            net, lines["f"], lines["t"], length_km=1.0, r_ohm_per_km=lines["r"], x_ohm_per_km=lines["x"],
            c_nf_per_km=lines["c"], max_i_ka=lines["i"], index=lines["k"],
            name=[f"branch{k + 1}" for k in lines["k"]])
    if imps["k"]:
        pp.create_impedances(
            net, imps["f"], imps["t"], rft_pu=[z.real for z in imps["z_ft"]], xft_pu=[z.imag for z in imps["z_ft"]],
            sn_mva=s_base, rtf_pu=[z.real for z in imps["z_tf"]], xtf_pu=[z.imag for z in imps["z_tf"]],
            gf_pu=[y.real for y in imps["sh_f"]], bf_pu=[y.imag for y in imps["sh_f"]],
            gt_pu=[y.real for y in imps["sh_t"]], bt_pu=[y.imag for y in imps["sh_t"]],
            index=imps["k"], name=[f"branch{k + 1}" for k in imps["k"]])

    load_rows = [(number, p_mw, q_mvar) for number, (p_mw, q_mvar) in load_values.items()
                 if p_mw != 0 or q_mvar != 0 or (loads and number in loads)]
    if load_rows:
        numbers = [row[0] for row in load_rows]
        pp.create_loads(net, numbers, p_mw=[row[1] for row in load_rows], q_mvar=[row[2] for row in load_rows],
                        name=[f"load{b}" for b in numbers], index=numbers, controllable=False)

    inverters = network.inverters
    if inverters:
        p_set = [p_inv.get(g.bus, 0.0) for g in inverters]
        q_set = [q_inv.get(g.bus, 0.0) for g in inverters]
        limits: dict[str, list] = {key: [] for key in ("min_p_mw", "max_p_mw", "min_q_mvar", "max_q_mvar")}
        for gen, p_mw in zip(inverters, p_set):
            p_min, p_max = (p_mw, p_mw) if fix_p else (gen.p_min_mw, gen.p_max_mw)
            q_min, q_max = gen.q_min_mvar, gen.q_max_mvar
            if fix_p and gen.s_rating_mva > 0:
                q_cap = math.sqrt(max(gen.s_rating_mva ** 2 - p_mw ** 2, 0.0))
                q_min, q_max = max(q_min, -q_cap), min(q_max, q_cap)
            for key, value in zip(limits, (p_min, p_max, q_min, q_max)):
                limits[key].append(value)
        extra = limits if controllable else {}
        pp.create_sgens(net, [g.bus for g in inverters], p_mw=p_set, q_mvar=q_set,
                        sn_mva=[g.s_rating_mva if g.s_rating_mva > 0 else float("nan") for g in inverters],
                        name=[f"inv{g.bus}" for g in inverters], index=[g.bus for g in inverters],
                        controllable=bool(controllable), **extra)

    sub = network.substation
    eg_kwargs: dict = {}
    if sub is not None:
        eg_kwargs = dict(min_p_mw=sub.p_min_mw, max_p_mw=sub.p_max_mw,
                         min_q_mvar=sub.q_min_mvar, max_q_mvar=sub.q_max_mvar)
    eg = pp.create_ext_grid(net, slack.number, vm_pu=slack.v_pu if v_slack_pu is None else float(v_slack_pu),
                            va_degree=slack.angle_deg, name="substation",
                            controllable=bool(ext_grid_controllable), **eg_kwargs)
    if slack_cost_per_mw is not None:
        pp.create_poly_cost(net, eg, "ext_grid", cp1_eur_per_mw=float(slack_cost_per_mw))
    return net


def run_pandapower_pf(net: pp.pandapowerNet, *, tolerance_mva: float = 1e-10) -> pp.pandapowerNet:
    """Run pandapower's Newton-Raphson from a flat start at a tight tolerance; returns ``net``."""
    pp.runpp(net, algorithm="nr", calculate_voltage_angles=True, init="flat", tolerance_mva=tolerance_mva,
             max_iteration=50, numba=False, voltage_depend_loads=False, check_connectivity=True)
    return net
