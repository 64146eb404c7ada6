"""``pvq experiment controllers``: one scenario dispatched by each controller, with and without faults.

Every (controller, fault) pair is a full run (:func:`pvq_nodes.launch.execution.run_scenario`) of the same
scenario, in lock-step by default so that the comparison is exact; every variant is loaded and validated before
the first run starts. A record per run: the grid's energy losses, voltage violation and utility Q
(:func:`pvq_nodes.report.experiment.run_metrics`), the time each dispatch took the controller
(``DispatcherStatus.solve_ms``) and the commands, curves and setpoints sent. Output and metrics: docs/controllers.md ("Comparing
controllers").
"""

from __future__ import annotations

import statistics
import sys
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, Mapping, Sequence, TextIO

from pvq_nodes.core.scenario import Scenario

from .experiment import (ExperimentError, _split, checked_variant, fault_presets, fresh_folder, run_overrides,
                         run_variant, table_cell as cell, write_outputs)

__all__ = ["CONTROLLERS", "ControllerVariant", "plan_controllers", "run_controllers"]

_PLUGINS = "pvq_nodes.core.controllers"
#: The named controllers and the scenario overrides that make them dispatch; any ``package.module:Class`` is a
#: plug-in besides.
CONTROLLERS: dict[str, dict[str, Any]] = {
    "opf": {"dispatch": {"mode": "opf"}},
    "lindistflow": {"dispatch": {"mode": "plugin", "controller": f"{_PLUGINS}.lindistflow:LinDistFlow"}},
    "unity": {"dispatch": {"mode": "plugin", "controller": f"{_PLUGINS}.unity:UnityPowerFactor"}},
    "zero": {"dispatch": {"mode": "zero"}},
    "volt_var": {"dispatch": {"mode": "local"}, "fallback": {"mode": "volt_var"}},
    "volt_var_opt": {"dispatch": {"mode": "plugin", "controller": f"{_PLUGINS}.volt_var_opt:OptimisedVoltVar"},
                     "fallback": {"mode": "volt_var"}},
    "distributed": {"dispatch": {"mode": "distributed"}},
}
NO_FAULT = "none"
#: commands, curves, setpoints and agent messages a run sends (its messages on the SCADA links)
_SENT_SUFFIXES = ("/q_cmd", "/volt_var_curve", "/exchange")
_SETPOINT_TOPIC = "/substation/v_setpoint"


@dataclass(frozen=True)
class ControllerVariant:
    """One run of the comparison."""

    key: str                 # folder name: <controller>__<fault>
    controller: str
    fault: str               # a preset name, or "none"
    scenario: Scenario


def _overrides(controller: str) -> dict[str, Any]:
    if controller in CONTROLLERS:
        return CONTROLLERS[controller]
    if ":" in controller:
        return {"dispatch": {"mode": "plugin", "controller": controller}}
    raise ExperimentError(f"--controllers: {controller!r} is not a controller (one of {', '.join(CONTROLLERS)}, "
                          f"or a plug-in as package.module:Class)")


def plan_controllers(scenario: str, controllers: str | Sequence[str], faults: str | Sequence[str] = (), *,
                     pace: str | None = "lockstep", rtf: float | None = None) -> list[ControllerVariant]:
    """Every run of the comparison, each scenario loaded and validated (nothing starts): every controller
    without faults, then under each fault preset.

    :raises ExperimentError: an unknown controller or preset, or a variant that does not load or cannot run at
        its pace.
    """
    names = _split(controllers, "controllers")
    presets = fault_presets(faults, NO_FAULT)
    common = run_overrides(pace, rtf)
    variants = []
    for fault, preset in presets.items():
        for controller in names:
            key = f"{controller.replace(':', '.')}__{fault}"
            loaded = checked_variant(scenario, {**common, **_overrides(controller), "faults": preset}, key)
            variants.append(ControllerVariant(key, controller, fault, loaded))
    return variants


def _compute(series: Any) -> dict[str, Any]:
    """Dispatch compute time (ms: mean, max) and the commands the run sent, from its series. The agents of
    mode distributed compute side by side: a dispatch's time is its slowest agent's."""
    solve = [d.solve_ms for d in (series.dispatches if series is not None else []) if d.solve_ms >= 0.0]
    if series is not None and series.agent_compute_ms:
        solve = [max(per_agent.values()) for _, per_agent in sorted(series.agent_compute_ms.items())]
    counts: Mapping[str, int] = series.message_counts if series is not None else {}
    sent = sum(n for topic, n in counts.items() if topic.endswith(_SENT_SUFFIXES) or topic == _SETPOINT_TOPIC)
    return {"dispatches": len(solve), "solve_ms_mean": statistics.fmean(solve) if solve else None,
            "solve_ms_max": max(solve) if solve else None, "messages_sent": sent}


def _say(stream: TextIO | None, text: str) -> None:
    if stream is not None:
        print(text, file=stream, flush=True)


def format_controllers(records: Sequence[Mapping[str, Any]]) -> str:
    """The records as a table, one line each."""
    lines = [f"{'controller':<36} {'fault':<14} {'losses kWh':>11} {'V viol pu.s':>11} {'util Q Mvarh':>12} "
             f"{'solve ms':>9} {'msgs':>6}  result"]
    for r in records:
        lines.append(f"{r['controller']:<36} {r['fault']:<14} {cell(r.get('energy_loss_kwh'), '11.6f')} "
                     f"{cell(r.get('voltage_violation_pu_s'), '11.5f')} {cell(r.get('utility_q_mvarh'), '12.6f')} "
                     f"{cell(r.get('solve_ms_mean'), '9.2f')} {cell(r.get('messages_sent'), '6d')}  "
                     f"{'failed' if r.get('failed') else 'degraded' if r.get('degraded') else 'ok'}")
    return "\n".join(lines) + "\n"


def run_controllers(variants: Sequence[ControllerVariant], out_dir: str | Path, *, scenario_name: str,
                    domain_id: int | None = None, plots: bool = True,
                    stream: TextIO | None = sys.stderr) -> tuple[int, Path, list[dict[str, Any]]]:
    """Run every variant into ``out_dir/<key>``; write experiment.json, experiment.txt (and a figure).

    A run that fails is recorded (``"failed": true``) and the comparison goes on; the exit code is then 1.
    :returns: ``(exit code, output folder, records)``.
    """
    out = fresh_folder(out_dir)
    records: list[dict[str, Any]] = []
    for k, v in enumerate(variants, 1):
        _say(stream, f"pvq experiment: [{k}/{len(variants)}] {v.key}")
        run, common = run_variant(v.scenario, v.key, out, domain_id=domain_id, plots=plots, stream=stream)
        record: dict[str, Any] = {"controller": v.controller, "fault": v.fault,
                                  "dispatch_mode": v.scenario.dispatch.mode.value, **common}
        record.update(_compute(run.series))
        records.append(record)
    doc = {"experiment": "controllers", "scenario": scenario_name,
           "created": datetime.now(timezone.utc).isoformat(timespec="seconds"),
           "controllers": list(dict.fromkeys(v.controller for v in variants)),
           "faults": list(dict.fromkeys(v.fault for v in variants)), "records": records,
           "failed": [r["variant"] for r in records if r["failed"]]}
    write_outputs(out, doc, f"controllers on {scenario_name}\n\n" + format_controllers(records), stream)
    if plots:
        from pvq_nodes.report.plots import plot_controllers
        plot_controllers(records, out)
    return (1 if doc["failed"] else 0), out, records
