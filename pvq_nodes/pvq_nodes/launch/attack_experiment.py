"""``pvq experiment attacks``: a scenario attacked in each way, with authentication on and off, against the
same scenario unattacked.

Every run is a full ``pvq run`` (:func:`pvq_nodes.launch.execution.run_scenario`) of the scenario with one
``attacks:`` entry (:mod:`pvq_nodes.core.attacks`) on a default target of the scenario (the first monitored
meter, the first plant, ...), from ``from_s`` to the end; every variant is loaded before the first starts.
Output: ``<out>/<variant>/`` runs, ``experiment.json``, ``experiment.txt`` and ``attacks.png`` (docs/security.md,
"Attack experiments").
"""

from __future__ import annotations

import json
import sys
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, Sequence, TextIO

from pvq_nodes.core.attacks import ATTACK_KINDS
from pvq_nodes.core.scenario import Scenario, ScenarioError, load_scenario

from .experiment import ExperimentError, _json_safe, _say, _split

__all__ = ["AttackVariant", "default_target", "plan_attacks", "run_attack_experiment"]

BASELINE = "baseline"
DEFAULT_FROM_S = 0.2


@dataclass(frozen=True)
class AttackVariant:
    key: str                      # folder name: baseline, <attack>__auth_on, <attack>__auth_off
    attack: dict[str, Any] | None
    authenticated: bool
    scenario: Scenario


def default_target(scenario: Scenario, kind: str) -> dict[str, Any]:
    """The ``bus`` / ``breaker`` of an attack of ``kind`` on ``scenario``: the first monitored meter (else the
    first meter), the first plant (``flood``: the last), the first breaker of the first meter with breakers.

    :raises ExperimentError: the scenario has nothing the kind can attack."""
    needs = ATTACK_KINDS[kind][1]
    meters = list(scenario.dispatch.monitored_loads) or [ld.bus for ld in scenario.loads]
    plants = [p.bus for p in scenario.plants]
    if needs == "meter" and meters:
        return {"bus": int(meters[0])}
    if needs == "inverter" and plants:
        return {"bus": int(plants[-1] if kind == "flood" else plants[0])}
    if needs == "breaker":
        for load in scenario.loads:
            if load.branches:
                return {"bus": int(load.bus), "breaker": load.branches[0].breaker}
    if not needs:
        return {}
    raise ExperimentError(f"--attacks: {kind} needs a {needs}, and scenario {scenario.name!r} has none")


def plan_attacks(scenario_spec: str, attacks: str | Sequence[str] | None = None, *,
                 from_s: float = DEFAULT_FROM_S, rtf: float | None = None) -> list[AttackVariant]:
    """The baseline and, per attack, a run with authentication and one without; each scenario loaded.

    :raises ExperimentError: an unknown attack, or a variant that does not load (the message names it)."""
    kinds = list(ATTACK_KINDS) if attacks is None else _split(attacks, "attacks")
    for kind in kinds:
        if kind not in ATTACK_KINDS:
            raise ExperimentError(f"--attacks: {kind!r} is not an attack (one of {', '.join(ATTACK_KINDS)})")
    common: dict[str, Any] = {"real_time_factor": float(rtf)} if rtf is not None else {}

    def load(key: str, overrides: dict[str, Any]) -> Scenario:
        try:
            return load_scenario(scenario_spec, overrides={**common, **overrides})
        except ScenarioError as exc:
            raise ExperimentError(f"variant {key}: {exc}") from None

    base = load(BASELINE, {})
    if base.attacks:
        raise ExperimentError(f"scenario {base.name!r} has attacks of its own; the experiment adds one per run")
    variants = [AttackVariant(BASELINE, None, True, base)]
    for kind in kinds:
        entry = {"kind": kind, "from_s": float(from_s), **default_target(base, kind)}
        for authenticated in (True, False):
            key = f"{kind}__auth_{'on' if authenticated else 'off'}"
            overrides: dict[str, Any] = {"attacks": [entry]}
            if not authenticated:
                overrides["security.authenticate"] = False
            scenario = load(key, overrides)
            variants.append(AttackVariant(key, scenario.attacks[0].record(), authenticated, scenario))
    return variants


def run_attack_experiment(variants: Sequence[AttackVariant], out_dir: str | Path, *, scenario_name: str,
                          domain_id: int | None = None, plots: bool = True,
                          stream: TextIO | None = sys.stderr) -> tuple[int, dict[str, Any]]:
    """Run every variant into ``out_dir/<key>``; write experiment.json, experiment.txt and (``plots``) the
    figure. Returns the exit code (1 when a run failed or the baseline saw security events) and the document."""
    from pvq_nodes.launch.execution import run_scenario
    from pvq_nodes.report.attacks import attack_record, format_attack_table

    out = Path(out_dir).expanduser().resolve()
    if out.exists() and any(out.iterdir()):
        raise ExperimentError(f"output folder {out} exists and is not empty")
    out.mkdir(parents=True, exist_ok=True)
    summaries: dict[str, dict[str, Any]] = {}
    failed: list[str] = []
    for k, variant in enumerate(variants, 1):
        _say(stream, f"pvq experiment: [{k}/{len(variants)}] {variant.key}")
        run = run_scenario(variant.scenario, out / variant.key, domain_id=domain_id, plots=False, stream=stream)
        if not run.ok or run.summary is None:
            failed.append(variant.key)
        summaries[variant.key] = run.summary or {}
    baseline = summaries.get(BASELINE, {})
    records = [dict(attack_record(summaries[v.key], baseline, attack=v.attack, authenticated=v.authenticated),
                    run_dir=str(out / v.key), failed=v.key in failed)
               for v in variants if v.attack is not None]
    clean = not (baseline.get("security_events") or {}).get("total")
    doc = {"experiment": "attacks", "scenario": scenario_name,
           "created": datetime.now(timezone.utc).isoformat(timespec="seconds"),
           "baseline": {key: baseline.get(key) for key in ("energy_losses_kwh", "v_min_pu", "v_max_pu",
                                                            "utility_q_mvar", "security_events", "result")},
           "baseline_clean": clean, "records": records, "failed": failed}
    (out / "experiment.json").write_text(json.dumps(_json_safe(doc), indent=2, allow_nan=False) + "\n")
    text = f"attack experiment on {scenario_name}\n\n" + format_attack_table(records, baseline)
    (out / "experiment.txt").write_text(text)
    _say(stream, text)
    if not clean:
        _say(stream, "pvq experiment: the baseline run has security events of its own: detection is not "
                     "the attacks' alone")
    if plots and records:
        from pvq_nodes.report.plots import plot_attacks
        plot_attacks(records, out / "attacks.png", title=f"attacks on {scenario_name}")
    return (1 if failed or not clean else 0), doc
