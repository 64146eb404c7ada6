"""The run folder, made before anything starts: the logs folder, the per-run keystore, a lock-step run's DDS profile
and the params file.

The run's session id is drawn by :func:`~.plan.plan_run`; :func:`prepare` writes what the nodes read at start.
"""

from __future__ import annotations

from pathlib import Path

from pvq_nodes.process.contract import PROFILES_FILE_VAR

from .node_params import write_params_file
from .plan import RunError, RunPlan, event_schedule

__all__ = ["make_run_keystore", "prepare"]


def prepare(plan: RunPlan) -> None:
    """Create the output folder, the logs folder, the per-run keystore (when the run has one), a lock-step run's
    DDS profile and the params file.

    :raises RunError: the bag folder exists already (the recorder never overwrites), a file cannot be written,
        or a process event cannot be executed.
    """
    event_schedule(plan)
    if plan.bag_dir.exists():
        raise RunError(f"output folder {plan.out_dir} already holds a bag; choose another --out")
    try:
        plan.logs_dir.mkdir(parents=True, exist_ok=True)
        make_run_keystore(plan)
        if plan.dds_profile:
            Path(plan.env[PROFILES_FILE_VAR]).write_text(plan.dds_profile, encoding="utf-8")
        write_params_file(plan.scenario, plan.params_path, output_dir=plan.bag_dir, domain_id=plan.domain_id)
    except OSError as exc:
        raise RunError(f"cannot write the run folder {plan.out_dir}: {exc}") from None


def make_run_keystore(plan: RunPlan) -> Path | None:
    """Write the per-run keystore of ``plan`` (a fresh key for exactly the run's devices, mode 0600; replacing
    the file a failed start of the same folder may have left: its keys were never used by a finished run);
    None when the run uses the scenario's keystore or none.

    :raises RunError: the keystore cannot be written (the message names the file).
    """
    from pvq_nodes.core.auth import KeystoreError, controller_device, create_keystore, device_names
    from pvq_nodes.core.auth.operators import DEFAULT_OPERATOR, operator_device

    security = plan.scenario.security
    if not (security.enabled and security.per_run) or security.keystore is None:
        return None
    try:
        # the run's devices and its operators (security.operators, else one whose key `pvq breaker --run`
        # signs with)
        operators = [name for name, _ in security.operators] if security.operators else [DEFAULT_OPERATOR]
        external = plan.scenario.dispatch.external     # an external controller's key (docs/controllers.md)
        create_keystore(security.keystore, device_names(plan.scenario.plant_buses, plan.scenario.meter_buses)
                        + [operator_device(name) for name in operators]
                        + ([controller_device(external)] if external else []), overwrite=True)
    except KeystoreError as exc:
        raise RunError(f"cannot write the run's keystore: {exc}") from None
    return security.keystore
