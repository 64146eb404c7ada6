"""What an external controller did in a run (``dispatch.mode: external``), read from the run's series.

:func:`external_record` counts, per plant, the Qcmds the bag holds on its topic and the share of its telemetry
samples in which the inverter followed a command (``control_mode`` dispatched). A plant that never followed one
is a reason for the run's ``degraded`` result, with what its inverter said about the commands it refused: a
controller that nobody hears is never a silent run (docs/controllers.md, "External controllers"). Pure.
"""

from __future__ import annotations

from typing import Any, Sequence

from .summary import RunSeries

__all__ = ["MODE_DISPATCHED", "external_record"]

#: ``InverterTelemetry.MODE_DISPATCHED``: following a command
MODE_DISPATCHED = 0


def external_record(series: RunSeries, plant_buses: Sequence[int], controller: str
                    ) -> tuple[dict[str, Any], list[str]]:
    """``(summary.json's "external_controller" record, degraded reasons)`` of ``controller``'s run."""
    plants: dict[str, Any] = {}
    reasons: list[str] = []
    for bus in plant_buses:
        samples = series.inverters.get(int(bus), [])
        followed = sum(1 for s in samples if s.control_mode == MODE_DISPATCHED)
        commands = len(series.commands.get(int(bus), []))
        share = followed / len(samples) if samples else 0.0
        plants[str(bus)] = {"commands_recorded": commands, "telemetry_samples": len(samples),
                            "followed_share": round(share, 4)}
        if followed == 0:
            why = (f"{commands} Qcmds recorded on its topic, none taken (see its commands_rejected / "
                   f"last_rejection, and the security events)" if commands else "no Qcmd recorded on its topic")
            reasons.append(f"external controller {controller}: the inverter at bus {bus} never followed a command "
                           f"({why})")
    return {"controller": controller, "plants": plants}, reasons
