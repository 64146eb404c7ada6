"""``pvq experiment controllers`` planning (nothing runs): variants, their dispatch modes, and refusals."""

from __future__ import annotations

import pytest

from pvq_nodes.launch.controller_experiment import format_controllers, plan_controllers
from pvq_nodes.launch.experiment import ExperimentError


def test_every_controller_without_and_with_each_fault_in_lockstep():
    variants = plan_controllers("variable_load", "opf,lindistflow,zero,volt_var,pvq_nodes.core.controllers.unity:"
                                "UnityPowerFactor", "loss30")
    assert [v.key for v in variants[:5]] == ["opf__none", "lindistflow__none", "zero__none", "volt_var__none",
                                            "pvq_nodes.core.controllers.unity.UnityPowerFactor__none"]
    assert len(variants) == 10 and all(v.scenario.lockstep for v in variants)
    modes = {v.controller: v.scenario.dispatch.mode.value for v in variants}
    assert modes == {"opf": "opf", "lindistflow": "plugin", "zero": "zero", "volt_var": "local",
                     "pvq_nodes.core.controllers.unity:UnityPowerFactor": "plugin"}
    faulted = [v for v in variants if v.fault == "loss30"]
    assert all(v.scenario.link_faults.links for v in faulted)
    assert not any(v.scenario.link_faults.links for v in variants if v.fault == "none")
    assert plan_controllers("variable_load", "opf", pace="realtime")[0].scenario.lockstep is False
    distributed = plan_controllers("variable_load", "distributed")[0].scenario
    assert distributed.dispatch.mode.value == "distributed" and distributed.lockstep


@pytest.mark.parametrize("controllers, faults, text", [
    ("opf,nope", "", "'nope' is not a controller"),
    ("opf,opf", "", "names one twice"),
    ("opf", "no_such_preset", "--faults"),
    ("no_module_here:Thing", "", "variant no_module_here.Thing__none"),
])
def test_bad_choices_are_refused_before_anything_runs(controllers, faults, text):
    with pytest.raises(ExperimentError, match=text):
        plan_controllers("variable_load", controllers, faults)


def test_the_table_marks_failed_and_missing_values():
    text = format_controllers([{"controller": "opf", "fault": "none", "energy_loss_kwh": 0.065, "messages_sent": 24},
                               {"controller": "x", "fault": "none", "failed": True}])
    lines = text.splitlines()
    assert lines[1].startswith("opf") and lines[1].endswith("ok") and "0.065000" in lines[1]
    assert lines[2].endswith("failed") and " - " in lines[2]


def test_volt_var_opt_runs_with_the_volt_var_fallback():
    [variant] = plan_controllers("variable_load", "volt_var_opt")
    assert variant.scenario.dispatch.controller.endswith("volt_var_opt:OptimisedVoltVar")
    assert all(p.fallback.mode == "volt_var" for p in variant.scenario.plants)
