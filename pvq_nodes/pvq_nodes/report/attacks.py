"""The records of ``pvq experiment attacks``: each attacked run against the unattacked one, and its table.

:func:`attack_record` reads what a run's ``summary.json`` holds: whether its security events saw the attack
(``detected``, ``detect_s`` after the attack began), and its effect against the baseline run: losses, the
voltage band, utility Q and the largest change of any dispatch's Qcmd. :func:`format_attack_table` is
``experiment.txt``. No ROS (docs/security.md, "Attack experiments").
"""

from __future__ import annotations

from typing import Any, Mapping, Sequence

__all__ = ["attack_record", "format_attack_table", "qcmd_change_mvar"]


def qcmd_change_mvar(dispatches: Sequence[Mapping[str, Any]], baseline: Sequence[Mapping[str, Any]]) -> float | None:
    """The largest |Qcmd - baseline Qcmd| over the dispatches both runs made at the same time (None: none in
    common)."""
    by_t = {round(float(d["t_s"]), 6): d["q_cmd_mvar"] for d in baseline}
    changes = [abs(float(q) - float(by_t[t][bus])) for d in dispatches
               if (t := round(float(d["t_s"]), 6)) in by_t for bus, q in d["q_cmd_mvar"].items() if bus in by_t[t]]
    return max(changes) if changes else None


def _pct(value: Any, base: Any) -> float | None:
    if value is None or base is None or not base:
        return None
    return (float(value) - float(base)) / abs(float(base)) * 100.0


def attack_record(summary: Mapping[str, Any], baseline: Mapping[str, Any], *, attack: Mapping[str, Any],
                  authenticated: bool) -> dict[str, Any]:
    """One row: the attack, the authentication, detection and effect (see the module docstring)."""
    events = summary.get("security_events") or {}
    rows = events.get("events") or []
    firsts = [float(r["first_s"]) for r in rows]
    from_s = float(attack["from_s"])
    q = summary.get("utility_q_mvar") or {}
    q_base = baseline.get("utility_q_mvar") or {}
    return {
        "attack": attack["kind"], "target": attack.get("target", ""), "from_s": from_s,
        "authenticated": authenticated,
        "detected": bool(events.get("total")),
        "detect_s": max(0.0, min(firsts) - from_s) if firsts else None,
        "events": int(events.get("total") or 0),
        "event_kinds": dict(events.get("by_kind") or {}),
        "energy_losses_kwh": summary.get("energy_losses_kwh"),
        "losses_vs_baseline_pct": _pct(summary.get("energy_losses_kwh"), baseline.get("energy_losses_kwh")),
        "v_min_pu": summary.get("v_min_pu"), "v_max_pu": summary.get("v_max_pu"),
        "utility_q_mean_mvar": q.get("mean"),
        "utility_q_vs_baseline_mvar": (None if q.get("mean") is None or q_base.get("mean") is None
                                       else float(q["mean"]) - float(q_base["mean"])),
        "max_qcmd_change_mvar": qcmd_change_mvar(summary.get("dispatches") or [], baseline.get("dispatches") or []),
        "result": summary.get("result"),
    }


def _n(value: Any, fmt: str) -> str:
    return "-" if value is None else format(value, fmt)


def format_attack_table(records: Sequence[Mapping[str, Any]], baseline: Mapping[str, Any]) -> str:
    """``experiment.txt``: the baseline, then one line per (attack, authentication)."""
    header = (f"{'attack':<17} {'target':<18} {'auth':<4} {'detected':<8} {'detect s':>8} {'events':>7} "
              f"{'loss kWh':>9} {'vs base %':>9} {'V min':>6} {'V max':>6} {'dQutil Mvar':>11} "
              f"{'max dQcmd Mvar':>14}")
    q = baseline.get("utility_q_mvar") or {}
    lines = [f"baseline (no attack, authenticated): losses {_n(baseline.get('energy_losses_kwh'), '.5f')} kWh, "
             f"V {_n(baseline.get('v_min_pu'), '.4f')}..{_n(baseline.get('v_max_pu'), '.4f')} pu, utility Q mean "
             f"{_n(q.get('mean'), '.3f')} Mvar, security events "
             f"{(baseline.get('security_events') or {}).get('total', 0)}", "", header, "-" * len(header)]
    for r in records:
        lines.append(
            f"{r['attack']:<17} {r['target'] or '-':<18} {'on' if r['authenticated'] else 'off':<4} "
            f"{'yes' if r['detected'] else 'no':<8} {_n(r['detect_s'], '8.2f')} {r['events']:>7} "
            f"{_n(r['energy_losses_kwh'], '9.5f')} {_n(r['losses_vs_baseline_pct'], '+9.2f')} "
            f"{_n(r['v_min_pu'], '6.3f')} {_n(r['v_max_pu'], '6.3f')} {_n(r['utility_q_vs_baseline_mvar'], '+11.3f')} "
            f"{_n(r['max_qcmd_change_mvar'], '14.3f')}")
    return "\n".join(lines) + "\n"
