"""``pvq experiment observability``: what less than perfect knowledge of the loads costs the dispatch.

One scenario, run (lock-step by default, so the runs differ only in what the dispatcher knows) as:

* ``perfect``: every meter reaches SCADA, no estimator: the reference;
* at each metering level (a share of the meters, evenly spread; 0 = the substation's measurements only):
  ``telemetry_<L>`` (no estimator: an unmetered or lost load is its case-file value, as the dispatcher has
  always done) and ``se_<L>`` (the state estimator, a lost meter its pseudo-measurement); under a fault preset
  also ``se_hold_<L>`` (the estimator holding a lost meter's last sample; not at level 0).

A record per run: the grid's energy losses, voltage violation and utility Q
(:func:`pvq_nodes.report.experiment.run_metrics`), the losses against ``perfect``'s under the same fault (the
OPF's suboptimality) and, for the estimator's runs, the estimation error
(:func:`pvq_nodes.report.estimation_metrics.estimation_metrics`). Output: docs/estimation.md ("The experiment").
"""

from __future__ import annotations

import sys
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, Mapping, Sequence, TextIO

from pvq_nodes.core.scenario import Scenario, ScenarioError, load_scenario
from pvq_nodes.core.scenario.generate import spread

from .experiment import (ExperimentError, _split, checked_variant, fault_presets, fresh_folder, run_overrides,
                         run_variant, table_cell as cell, write_outputs)

__all__ = ["ObservabilityVariant", "format_observability", "metered_buses", "plan_observability",
           "run_observability"]

NO_FAULT = "none"
DEFAULT_LEVELS = "0,50"


@dataclass(frozen=True)
class ObservabilityVariant:
    """One run of the experiment."""

    key: str                  # folder name: <knowledge>__<fault>
    knowledge: str            # perfect, telemetry_<L>, se_<L>, se_hold_<L>
    level_pct: float          # share of the meters that reach SCADA
    fault: str
    scenario: Scenario


def metered_buses(meters: Sequence[int], level_pct: float) -> list[int]:
    """``level_pct`` percent of ``meters`` (rounded), evenly spread over the list (first and last when >= 2)."""
    return spread(meters, int(round(len(meters) * level_pct / 100.0)))


def _levels(text: str | Sequence[str]) -> list[float]:
    levels = []
    for item in _split(text, "metering"):
        word = item.rstrip("%")
        value = 0.0 if word == "substation" else None
        if value is None:
            try:
                value = float(word)
            except ValueError:
                value = -1.0
        if not 0.0 <= value <= 100.0:
            raise ExperimentError(f"--metering: {item!r} is not a share of the meters (0..100, or substation)")
        levels.append(value)
    return levels


def _label(level: float) -> str:
    return f"{level:g}".replace(".", "p")


def plan_observability(scenario: str, metering: str | Sequence[str] = DEFAULT_LEVELS,
                       faults: str | Sequence[str] = (), *, pace: str | None = "lockstep",
                       rtf: float | None = None) -> list[ObservabilityVariant]:
    """Every run of the experiment, each scenario loaded and validated (nothing starts).

    :raises ExperimentError: a bad level, an unknown preset, or a variant that does not load or cannot run.
    """
    levels = _levels(metering)
    presets = fault_presets(faults, NO_FAULT)
    try:
        base = load_scenario(scenario)
    except ScenarioError as exc:
        raise ExperimentError(str(exc)) from None
    meters = [ld.bus for ld in base.loads]
    if not meters:
        raise ExperimentError(f"{base.name}: no loads entries: there is nothing to meter or estimate")
    common = run_overrides(pace, rtf)
    variants = []
    raw = {"estimation.mode": "none"}
    wls = {"estimation.mode": "wls", "estimation.lost_meter": "pseudo"}
    hold = {"estimation.mode": "wls", "estimation.lost_meter": "hold"}
    for fault, preset in presets.items():
        # (knowledge, metering level, meters reaching SCADA, estimation overrides)
        runs: list[tuple[str, float, list[int], dict[str, str]]] = [("perfect", 100.0, meters, raw)]
        for level in levels:
            metered = metered_buses(meters, level)
            runs += [(f"telemetry_{_label(level)}", level, metered, raw), (f"se_{_label(level)}", level, metered, wls)]
            if preset is not None and metered:        # holding needs a meter to lose
                runs.append((f"se_hold_{_label(level)}", level, metered, hold))
        for knowledge, level, metered, estimation in runs:
            key = f"{knowledge}__{fault}"
            overrides = {**common, "faults": preset, "dispatch.monitored_loads": metered, **estimation}
            loaded = checked_variant(scenario, overrides, key)
            variants.append(ObservabilityVariant(key, knowledge, level, fault, loaded))
    return variants


def _estimation(bag_dir: Path, scenario: Scenario) -> dict[str, Any]:
    from pvq_nodes.report.estimation_metrics import ESTIMATION_TOPICS, estimation_metrics
    from pvq_nodes.ros.bag import read_messages

    def decoded():
        for message, reader in read_messages(bag_dir):
            if message.topic in ESTIMATION_TOPICS:
                yield message.topic, reader.deserialize(message.rawdata, message.msgtype)

    case = {b.number: (b.p_load_mw, b.q_load_mvar) for b in scenario.case.buses}
    return estimation_metrics(decoded(), case)


def format_observability(records: Sequence[Mapping[str, Any]]) -> str:
    """The records as a table, one line each."""
    lines = [f"{'knowledge':<16} {'fault':<14} {'meters':>6} {'losses kWh':>11} {'vs perfect':>10} "
             f"{'V viol pu.s':>11} {'V err pu':>9} {'P err MW':>9}  result"]
    for r in records:
        lines.append(f"{r['knowledge']:<16} {r['fault']:<14} {cell(r.get('meters'), '6d')} "
                     f"{cell(r.get('energy_loss_kwh'), '11.6f')} {cell(r.get('loss_vs_perfect_pct'), '+9.3f')}% "
                     f"{cell(r.get('voltage_violation_pu_s'), '11.5f')} {cell(r.get('v_error_mean_pu'), '9.5f')} "
                     f"{cell(r.get('load_error_mean_mw'), '9.4f')}  "
                     f"{'failed' if r.get('failed') else 'degraded' if r.get('degraded') else 'ok'}")
    return "\n".join(lines) + "\n"


def run_observability(variants: Sequence[ObservabilityVariant], out_dir: str | Path, *, scenario_name: str,
                      domain_id: int | None = None, plots: bool = True,
                      stream: TextIO | None = sys.stderr) -> tuple[int, Path, list[dict[str, Any]]]:
    """Run every variant into ``out_dir/<key>``; write experiment.json, experiment.txt (and a figure).

    A run that fails is recorded (``"failed": true``) and the experiment goes on; the exit code is then 1.
    """
    out = fresh_folder(out_dir)
    records: list[dict[str, Any]] = []
    for k, v in enumerate(variants, 1):
        if stream is not None:
            print(f"pvq experiment: [{k}/{len(variants)}] {v.key}", file=stream, flush=True)
        _run, common = run_variant(v.scenario, v.key, out, domain_id=domain_id, plots=plots, stream=stream)
        record: dict[str, Any] = {"knowledge": v.knowledge, "fault": v.fault, "metering_pct": v.level_pct,
                                  "meters": len(v.scenario.dispatch.monitored_loads),
                                  "estimation": v.scenario.estimation.mode, **common}
        if v.scenario.estimation.enabled and "metrics_error" not in record:
            try:
                record.update(_estimation(out / v.key / "bag", v.scenario))
            except Exception as exc:  # noqa: BLE001 - a run whose bag cannot be read is recorded, not fatal
                record["metrics_error"] = f"{type(exc).__name__}: {exc}"
        records.append(record)
    perfect = {r["fault"]: r.get("energy_loss_kwh") for r in records if r["knowledge"] == "perfect"}
    for r in records:
        ref, value = perfect.get(r["fault"]), r.get("energy_loss_kwh")
        r["loss_vs_perfect_pct"] = (100.0 * (value - ref) / ref if isinstance(ref, float) and ref
                                    and isinstance(value, float) else None)
    doc = {"experiment": "observability", "scenario": scenario_name,
           "created": datetime.now(timezone.utc).isoformat(timespec="seconds"),
           "metering_pct": sorted({v.level_pct for v in variants if v.knowledge != "perfect"}),
           "faults": list(dict.fromkeys(v.fault for v in variants)), "records": records,
           "failed": [r["variant"] for r in records if r["failed"]]}
    write_outputs(out, doc, f"observability on {scenario_name}\n\n" + format_observability(records), stream)
    if plots:
        from pvq_nodes.report.plots import plot_observability
        plot_observability(records, out)
    return (1 if doc["failed"] else 0), out, records
