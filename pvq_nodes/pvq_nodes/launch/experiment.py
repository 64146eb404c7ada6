"""``pvq experiment comm-loss``: one scenario under each (fault, fallback) combination, against the baselines.

Every variant is a full run (:func:`pvq_nodes.launch.execution.run_scenario`) of the same scenario with
overrides; every variant is loaded and validated before the first run starts. The variants, the output folder
and the metrics (:mod:`pvq_nodes.report.experiment`) are described in docs/comm-loss.md.
"""

from __future__ import annotations

import json
import sys
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, Mapping, Sequence, TextIO

from pvq_nodes.core.scenario import Scenario, ScenarioError, load_scenario

from .plan import RunError, check_pace

__all__ = ["ExperimentError", "ExperimentResult", "Variant", "fault_clear_times", "plan_experiment",
           "run_experiment", "LOCAL_STRATEGIES"]

#: The purely local strategies compared with the OPF (fallback modes run from the start).
LOCAL_STRATEGIES = ("unity", "volt_var")
OPF_BASELINE = "full_communication_opf"
#: The no-support baselines (every Qcmd 0), by the label their comparisons carry: at the substation voltage
#: the OPF chooses with every Q fixed at 0, and at the case file's voltage.
NO_SUPPORT_BASELINES = {"opf_voltage": "no_support_opf_voltage", "case_voltage": "no_support_case_voltage"}
_NO_SUPPORT_MODES = {"opf_voltage": "zero_q_opf_voltage", "case_voltage": "zero"}


class ExperimentError(ValueError):
    """An experiment that cannot be run as asked (unknown fault preset or fallback, a variant that does not
    load); the message names the option and the value."""


@dataclass(frozen=True)
class Variant:
    """One run of the experiment."""

    key: str                      # folder name and run id (``<group>__r<k>`` for repeat k of several)
    kind: str                     # fault | baseline | local
    fault: str | None
    fallback: str | None
    scenario: Scenario
    group: str = ""               # the record id its repeats share ("" = key)
    seed: int | None = None       # the fault layer's seed of this run (None without link faults)

    @property
    def record_id(self) -> str:
        return self.group or self.key


@dataclass
class ExperimentResult:
    out_dir: Path
    exit_code: int
    records: list[dict[str, Any]] = field(default_factory=list)
    baselines: dict[str, dict[str, Any]] = field(default_factory=dict)
    local: list[dict[str, Any]] = field(default_factory=list)
    failed: list[str] = field(default_factory=list)
    figures: list[Path] = field(default_factory=list)


def _split(text: str | Sequence[str], what: str) -> list[str]:
    items = [p.strip() for p in (text.split(",") if isinstance(text, str) else text) if p.strip()]
    if not items:
        raise ExperimentError(f"--{what}: needs at least one name")
    if len(set(items)) != len(items):
        raise ExperimentError(f"--{what}: names one twice: {','.join(items)}")
    return items


def _load_variant(scenario: str, overrides: Mapping[str, Any], key: str) -> Scenario:
    try:
        return load_scenario(scenario, overrides=dict(overrides))
    except ScenarioError as exc:
        raise ExperimentError(f"variant {key}: {exc}") from None


def checked_variant(scenario: str, overrides: Mapping[str, Any], key: str) -> Scenario:
    """Variant ``key``: ``scenario`` with ``overrides``, loaded and able to run at its pace.

    :raises ExperimentError: it does not load, or its pace cannot run it (the message names ``key``)."""
    loaded = _load_variant(scenario, overrides, key)
    try:
        check_pace(loaded)
    except RunError as exc:
        raise ExperimentError(f"variant {key}: {exc}") from None
    return loaded


def run_overrides(pace: str | None, rtf: float | None) -> dict[str, Any]:
    """The overrides every variant of an experiment shares: its ``pace`` and ``real_time_factor`` when given."""
    common: dict[str, Any] = {"real_time_factor": float(rtf)} if rtf is not None else {}
    if pace is not None:
        common["pace"] = str(pace)
    return common


def table_cell(value: Any, fmt: str) -> str:
    """A number in ``fmt`` (e.g. ``11.6f``); anything else ``-``, right-aligned to that width."""
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        return format(value, fmt)
    return format("-", ">" + fmt.lstrip("+").split(".")[0].rstrip("d"))


def plan_experiment(scenario: str, faults: str | Sequence[str], fallbacks: str | Sequence[str], *,
                    local: Sequence[str] = LOCAL_STRATEGIES, rtf: float | None = None,
                    repeats: int = 1, pace: str | None = None) -> list[Variant]:
    """Every run of the experiment, each scenario loaded and validated (nothing starts).

    ``pace`` (``realtime`` or ``lockstep``) sets every variant's pace (None: the scenario's); a lock-step
    variant with launcher actions (a preset's ``events`` or ``network``) is refused here, before any run.

    ``repeats`` > 1 runs every variant that many times (``<key>__r1``, ``<key>__r2``, ...); the fault variants'
    seeds are the preset's seed, seed + 1, ...

    :raises ExperimentError: unknown preset or fallback, a bad ``repeats``, or a variant whose scenario does
        not load.
    """
    if isinstance(repeats, bool) or not isinstance(repeats, int) or repeats < 1:
        raise ExperimentError(f"--repeats: must be an integer >= 1, got {repeats!r}")
    from pvq_nodes.core.local_control import FALLBACK_MODES
    from pvq_nodes.core.scenario import fault_preset_min_duration_s, load_fault_preset

    fault_names = _split(faults, "faults")
    fallback_names = _split(fallbacks, "fallbacks")
    for name in list(fallback_names) + list(local):
        if name not in FALLBACK_MODES:
            raise ExperimentError(f"--fallbacks: {name!r} is not a fallback (one of {', '.join(FALLBACK_MODES)})")
    presets = {}
    min_duration_s = 0.0
    for spec in fault_names:
        # a shipped name, or a preset file: its stem names the variants (and their folders)
        name = Path(spec).stem if spec.endswith((".yaml", ".yml")) or "/" in spec else spec
        if name in presets:
            raise ExperimentError(f"--faults: two presets are called {name!r}")
        try:
            presets[name] = load_fault_preset(spec)
            min_duration_s = max(min_duration_s, fault_preset_min_duration_s(spec) or 0.0)
        except (ScenarioError, ValueError, OSError) as exc:
            raise ExperimentError(f"--faults: {exc}") from None
    common = run_overrides(pace, rtf)
    # a preset that needs a longer run (min_duration_s) lengthens every variant, baselines included, so that
    # every record integrates over the same time
    if min_duration_s > _load_variant(scenario, {}, scenario).duration_s:
        common["duration_s"] = min_duration_s
    no_faults = {**common, "faults": None}
    # (key, kind, fault, fallback, overrides)
    planned: list[tuple[str, str, str | None, str | None, dict[str, Any]]] = [
        (OPF_BASELINE, "baseline", None, None, no_faults)]
    for label, key in NO_SUPPORT_BASELINES.items():
        planned.append((key, "baseline", None, None, {**no_faults, "dispatch": {"mode": _NO_SUPPORT_MODES[label]}}))
    for mode in local:
        planned.append((f"local_{mode}", "local", None, mode,
                        {**no_faults, "dispatch": {"mode": "local"}, "fallback": {"mode": mode}}))
    for fault in presets:
        for fallback in fallback_names:
            planned.append((f"{fault}__{fallback}", "fault", fault, fallback,
                            {**common, "faults": presets[fault], "fallback": {"mode": fallback}}))
    variants = []
    for key, kind, fault, fallback, overrides in planned:
        for k in range(repeats):
            run_key = key if repeats == 1 else f"{key}__r{k + 1}"
            variant_overrides = dict(overrides)
            if fault is not None:
                variant_overrides["faults"] = {**overrides["faults"],
                                               "seed": int(overrides["faults"].get("seed") or 0) + k}
            loaded = checked_variant(scenario, variant_overrides, run_key)
            seed = loaded.link_faults.seed if fault is not None else None
            variants.append(Variant(run_key, kind, fault, fallback, loaded, group=key if repeats > 1 else "",
                                    seed=seed))
    return variants


def fault_clear_times(scenario: Scenario) -> list[float]:
    """Sim times at which a fault of ``scenario`` clears: outage ends, ends of loss/latency windows, restarts
    of killed nodes, links brought back up, loss set back to 0 (sorted, unique)."""
    times: set[float] = set()
    table = getattr(scenario, "link_faults", None)
    for link in getattr(table, "links", ()) or ():
        for outage in link.outages:
            times.add(float(outage.to_s))
        impaired = link.loss_pct > 0 or link.latency_s > 0 or link.jitter_s > 0
        if impaired and link.to_s is not None:
            times.add(float(link.to_s))
    for event in getattr(scenario, "events", ()) or ():
        if event.restart_after_s is not None:
            times.add(float(event.at_s + event.restart_after_s))
    network = getattr(scenario, "network_faults", None)
    for action in getattr(network, "actions", ()) or ():
        if action.link == "up" or (action.loss_pct is not None and action.loss_pct == 0):
            times.add(float(action.at_s))
    return sorted(t for t in times if t < scenario.duration_s)


def _metrics(bag_dir: Path, scenario: Scenario) -> dict[str, Any]:
    from pvq_nodes.report.experiment import METRIC_TOPICS, run_metrics
    from pvq_nodes.ros.bag import read_messages

    def decoded():
        for message, reader in read_messages(bag_dir):
            if message.topic in METRIC_TOPICS \
                    or message.topic.endswith("/telemetry") and message.topic.startswith("/inverter/"):
                yield message.topic, reader.deserialize(message.rawdata, message.msgtype)

    return run_metrics(decoded(), clear_times_s=fault_clear_times(scenario), start_s=0.0,
                       end_s=scenario.duration_s).as_dict()


def _say(stream: TextIO | None, text: str) -> None:
    if stream is not None:
        print(text, file=stream, flush=True)


def fault_presets(faults: str | Sequence[str], no_fault: str) -> dict[str, Any]:
    """``{name: preset}`` of ``--faults`` (shipped names or YAML paths, named by their stem), after
    ``{no_fault: None}``.

    :raises ExperimentError: an unknown preset or one that does not load."""
    from pvq_nodes.core.scenario import load_fault_preset

    presets: dict[str, Any] = {no_fault: None}
    for spec in (_split(faults, "faults") if faults else []):
        name = Path(spec).stem if spec.endswith((".yaml", ".yml")) or "/" in spec else spec
        try:
            presets[name] = load_fault_preset(spec)
        except (ScenarioError, ValueError, OSError) as exc:
            raise ExperimentError(f"--faults: {exc}") from None
    return presets


def fresh_folder(out_dir: str | Path) -> Path:
    """``out_dir`` resolved and made, refused when it exists with something in it.

    :raises ExperimentError: it is not empty."""
    out = Path(out_dir).expanduser().resolve()
    if out.exists() and any(out.iterdir()):
        raise ExperimentError(f"output folder {out} exists and is not empty")
    out.mkdir(parents=True, exist_ok=True)
    return out


def run_variant(scenario: Scenario, key: str, out: Path, *, domain_id: int | None, plots: bool,
                stream: TextIO | None) -> tuple[Any, dict[str, Any]]:
    """Run one variant into ``out/key``: the run, and its record's common part (``variant``, ``pace``,
    ``run_dir``, ``exit_code``, ``failed``, ``degraded``, ``message`` when it failed, and the metrics of
    :func:`pvq_nodes.report.experiment.run_metrics`, or ``metrics_error`` when its bag cannot be read)."""
    from pvq_nodes.launch.execution import run_scenario

    run = run_scenario(scenario, out / key, domain_id=domain_id, plots=plots, stream=stream)
    record: dict[str, Any] = {"variant": key, "pace": scenario.pace.value, "run_dir": str(out / key),
                              "exit_code": run.exit_code, "failed": not run.ok, "degraded": list(run.degraded_reasons)}
    if not run.ok:
        record["message"] = run.message
    try:
        record.update(_metrics(out / key / "bag", scenario))
    except Exception as exc:  # noqa: BLE001 - a run whose bag cannot be read is recorded, not fatal
        record["metrics_error"] = f"{type(exc).__name__}: {exc}"
    return run, record


def write_outputs(out: Path, doc: Mapping[str, Any], text: str, stream: TextIO | None) -> None:
    """``experiment.json`` (strict JSON) and ``experiment.txt``; the text also to ``stream``."""
    (out / "experiment.json").write_text(json.dumps(_json_safe(dict(doc)), indent=2, allow_nan=False) + "\n")
    (out / "experiment.txt").write_text(text)
    _say(stream, text)


def run_experiment(variants: Sequence[Variant], out_dir: str | Path, *, scenario_name: str,
                   domain_id: int | None = None, plots: bool = True,
                   stream: TextIO | None = sys.stderr) -> ExperimentResult:
    """Run every variant into ``out_dir/<key>`` and write experiment.json, experiment.txt and figures.

    A variant whose run fails is recorded with its exit code and message (``"failed": true``) and the
    experiment goes on; the result's exit code is then 1.
    """
    from pvq_nodes.report.experiment import METRIC_KEYS, compare, comparison_keys, format_table, saving_split
    from pvq_nodes.report.repeats import aggregate_repeats

    out = fresh_folder(out_dir)
    result = ExperimentResult(out_dir=out, exit_code=0)
    raw: dict[str, dict[str, Any]] = {}
    series: dict[str, Any] = {}
    for k, variant in enumerate(variants, 1):
        _say(stream, f"pvq experiment: [{k}/{len(variants)}] {variant.key}")
        run, record = run_variant(variant.scenario, variant.key, out, domain_id=domain_id, plots=plots,
                                  stream=stream)
        record = {"variant": variant.key, "kind": variant.kind, "fault": variant.fault, "fallback": variant.fallback,
                  "seed": variant.seed, **record}
        if run.degraded:
            _say(stream, f"pvq experiment: {variant.key} fell behind real time; its figures carry that noise")
        if not run.ok:
            result.failed.append(variant.key)
        raw[variant.key] = record
        series.setdefault(variant.record_id, run.series)
    groups: dict[str, list[Variant]] = {}
    for variant in variants:
        groups.setdefault(variant.record_id, []).append(variant)
    repeated = any(len(members) > 1 for members in groups.values())

    def merged(members: list[Variant], records: list[dict[str, Any]], keys: Sequence[str]) -> dict[str, Any]:
        return (aggregate_repeats(records, keys, variant=members[0].record_id) if repeated else records[0])

    # the baselines' means first: every run is compared with them
    means = {gid: merged(members, [raw[v.key] for v in members], METRIC_KEYS) for gid, members in groups.items()}
    opf = means.get(OPF_BASELINE)
    bases = {label: means.get(key) for label, key in NO_SUPPORT_BASELINES.items()}
    for gid, members in groups.items():
        runs = [compare(raw[v.key], opf=opf, no_support=bases) for v in members]
        record = merged(members, runs, METRIC_KEYS + comparison_keys(bases))
        kind = members[0].kind
        if kind == "baseline":
            result.baselines[gid] = record
        elif kind == "local":
            result.local.append(record)
        else:
            result.records.append(record)
    paces = sorted({v.scenario.pace.value for v in variants})
    doc = {
        "experiment": "comm-loss",
        "scenario": scenario_name,
        "created": datetime.now(timezone.utc).isoformat(timespec="seconds"),
        "repeats": max(len(members) for members in groups.values()) if groups else 0,
        "pace": paces[0] if len(paces) == 1 else paces,
        "records": result.records,
        "baselines": result.baselines,
        "local_strategies": result.local,
        "saving_split": saving_split(opf, bases["opf_voltage"], bases["case_voltage"]),
        "failed": result.failed,
    }
    table_rows = ([dict(r, fault=r["variant"], fallback="-") for r in result.baselines.values()]
                  + [dict(r, fault="local", fallback=r["fallback"]) for r in result.local] + result.records)
    text = f"comm-loss experiment on {scenario_name} (pace {', '.join(paces)})\n\n" + format_table(table_rows)
    write_outputs(out, doc, text, stream)
    if plots:
        from pvq_nodes.report.plots import plot_experiment
        result.figures = plot_experiment(table_rows, series, out)
    result.exit_code = 1 if result.failed else 0
    return result


def _json_safe(value: Any) -> Any:
    """NaN/inf -> None, recursively (experiment.json is strict JSON)."""
    import math

    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: _json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_json_safe(v) for v in value]
    return value
