"""An inverter's reactive-power controller: dispatched commands while they are fresh, else its fallback.

:class:`ReactivePowerController` takes commands through a :class:`~pvq_nodes.core.command_gate.CommandGate`
and, at each step, decides the Q setpoint (ramp-limited) with the control mode and link state to report.
No ROS; time is always an argument.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

from .command_gate import Command, CommandGate, Verifier
from .local_control import (FALLBACK_CONTROL_MODES, LINK_LOST, LINK_OK, LINK_STALE, MODE_DISPATCHED,
                            MODE_NO_COMMAND, FallbackSpec, clip_q_mvar, implied_q_mvar, q_capability_mvar)

__all__ = ["ControlDecision", "ReactivePowerController"]


@dataclass(frozen=True)
class ControlDecision:
    """What the controller decided at one step.

    :ivar q_setpoint_mvar: the reactive power to hand the plant model (ramp-limited, within the capability).
    :ivar q_target_mvar: where the setpoint is heading (the command or the fallback's value, clipped).
    :ivar control_mode: a ``MODE_*`` value.
    :ivar link_state: a ``LINK_*`` value.
    :ivar command_age_s: sim time since the last accepted command's issue time (-1 = none accepted).
    """

    q_setpoint_mvar: float
    q_target_mvar: float
    control_mode: int
    link_state: int
    command_age_s: float


class ReactivePowerController:
    """An inverter's reactive-power supervisor: dispatched commands while they are fresh, else its fallback.

    * Commands go through a :class:`CommandGate` (:meth:`offer`, allowing ``skew_s`` of clock skew); refusals
      are counted.
    * At each :meth:`step`: the last accepted command is *fresh* while its age (since ``issue_time``) is at
      most ``reversion_timeout_s`` and it has not expired; a fresh command is followed (``MODE_DISPATCHED``),
      a stale one hands over to the fallback (``FallbackSpec.mode``). Before any command the inverter runs
      its fallback if ``start_in_fallback``, else Q = 0 (``MODE_NO_COMMAND``).
    * Transitions are ramp-limited at ``s_rating_mva / ramp_time_s`` Mvar/s (``ramp_time_s`` 0 = a step):
      every change of mode, every move of a fallback target, and the approach to a command after a change
      of mode; once the setpoint has reached a dispatched command, later commands are followed as steps.
    * ``link_state``: LINK_LOST when the caller says the link is lost, else LINK_STALE when a command was
      accepted and is stale, else LINK_OK.
    * An accepted command beyond ``sqrt(S^2 - P^2)`` at the step where it takes effect counts as clipped.
    """

    def __init__(self, spec: FallbackSpec, bus: int, verifier: Verifier | None = None,
                 skew_s: float = 0.0) -> None:
        self.spec = spec
        self.gate = CommandGate(bus, verifier, skew_s)
        self._command: Command | None = None
        self._clip_pending = False
        self._q_setpoint_mvar = 0.0
        self._mode: int | None = None
        self._tracking = False          # DISPATCHED and caught up with the command: no ramp
        self.commands_accepted = 0
        self.commands_rejected = 0
        self.commands_clipped = 0
        self.curves_accepted = 0
        self.last_rejection = ""

    @property
    def command(self) -> Command | None:
        """The last accepted command (None before the first)."""
        return self._command

    def offer(self, command: Command, now_s: float) -> str | None:
        """Offer a received command; returns None when accepted, else the refusal reason (also counted)."""
        reason = self.gate.offer(command, now_s)
        if reason is None:
            self._command = command
            self._clip_pending = True
            self.commands_accepted += 1
        else:
            self.commands_rejected += 1
            self.last_rejection = reason
        return reason

    def set_volt_var_curve(self, v_pu: tuple[float, ...], q_pct: tuple[float, ...]) -> None:
        """A Volt-VAR curve set centrally (checked by a :class:`~pvq_nodes.core.volt_var_curve.CurveGate`): the
        ``volt_var`` fallback follows it from now on, also while it runs."""
        self.spec = replace(self.spec, volt_var_v_pu=tuple(v_pu), volt_var_q_pct=tuple(q_pct))
        self.curves_accepted += 1

    def command_fresh(self, now_s: float) -> bool:
        """True when a command was accepted and is neither older than the reversion timeout nor expired."""
        command = self._command
        if command is None:
            return False
        return now_s - command.issue_time_s <= self.spec.reversion_timeout_s and not command.expired(now_s)

    def step(self, now_s: float, dt_s: float, p_mw: float, s_rating_mva: float, v_pcc_pu: float,
             link_lost: bool) -> ControlDecision:
        """Decide the Q setpoint for the next ``dt_s`` of sim time.

        :param p_mw: the plant's present real power (for the capability and ``fixed_pf``).
        :param v_pcc_pu: the PCC voltage (for ``volt_var``).
        :param link_lost: the command link is lost (writer not alive, or deadline missed).
        :raises ValueError: non-finite inputs, ``dt_s < 0`` or ``s_rating_mva <= 0``.
        """
        for name, value in (("now_s", now_s), ("dt_s", dt_s), ("p_mw", p_mw), ("s_rating_mva", s_rating_mva),
                            ("v_pcc_pu", v_pcc_pu)):
            if not math.isfinite(value):
                raise ValueError(f"{name} must be finite, got {value!r}")
        if dt_s < 0.0 or s_rating_mva <= 0.0:
            raise ValueError(f"dt_s must be >= 0 and s_rating_mva > 0, got dt_s={dt_s!r}, "
                             f"s_rating_mva={s_rating_mva!r}")
        command = self._command
        q_max = q_capability_mvar(p_mw, s_rating_mva)
        if command is not None and self._clip_pending:
            self._clip_pending = False
            if abs(command.q_mvar) > q_max:
                self.commands_clipped += 1

        fresh = self.command_fresh(now_s)
        if fresh:
            mode = MODE_DISPATCHED
            target = clip_q_mvar(command.q_mvar, p_mw, s_rating_mva)
        elif command is not None or self.spec.start_in_fallback:
            mode = FALLBACK_CONTROL_MODES[self.spec.mode]
            target = implied_q_mvar(self.spec, last_command_mvar=None if command is None else command.q_mvar,
                                    p_mw=p_mw, s_rating_mva=s_rating_mva, v_pu=v_pcc_pu)
        else:
            mode = MODE_NO_COMMAND
            target = 0.0

        if mode != self._mode:
            self._tracking = False
            self._mode = mode
        if self._tracking or self.spec.ramp_time_s == 0.0:
            setpoint = target
        else:
            max_step = s_rating_mva / self.spec.ramp_time_s * dt_s
            gap = target - self._q_setpoint_mvar
            if abs(gap) <= max_step:
                setpoint = target
                self._tracking = mode == MODE_DISPATCHED
            else:
                setpoint = self._q_setpoint_mvar + math.copysign(max_step, gap)
        setpoint = min(max(setpoint, -q_max), q_max)
        self._q_setpoint_mvar = setpoint

        if link_lost:
            link_state = LINK_LOST
        elif command is not None and not fresh:
            link_state = LINK_STALE
        else:
            link_state = LINK_OK
        age_s = -1.0 if command is None else max(now_s - command.issue_time_s, 0.0)
        return ControlDecision(q_setpoint_mvar=setpoint, q_target_mvar=target, control_mode=mode,
                               link_state=link_state, command_age_s=age_s)
