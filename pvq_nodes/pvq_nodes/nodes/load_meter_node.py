"""load_meter_node: one load bus -- switched load branches behind breakers, their timed logic, a meter.

Every ``telemetry_period_s`` of sim time it applies the scheduled breaker operations that are due
(:class:`pvq_nodes.core.breakers.BreakerPanel`) and publishes the load it draws on ``/physics/injections``
(physics plane) and ``LoadMeterTelemetry`` (load convention) on ``/meter/bus<N>/telemetry``; a meter with a
longer ``report_period_s`` reports only at its first period and then at each multiple of it;
``/meter/bus<N>/operate_breaker`` opens or closes one breaker now. Without
breakers it meters a constant load. Its telemetry writer offers the period (wall time) as deadline and
``liveliness_lease_s``. Parameters: docs/architecture.md; details: docs/msgpath.md ("The load meter node").
"""

from __future__ import annotations

import math
import sys

from pvq_msgs.msg import FeederState, LoadMeterTelemetry
from pvq_msgs.srv import OperateBreaker

from pvq_nodes.core.auth import meter_device
from pvq_nodes.core.auth.operators import BreakerRequest
from pvq_nodes.core.breakers import BreakerAction, BreakerError, BreakerPanel, LoadBranch, ScheduledOperation
from pvq_nodes.core.casefile import read_case
from pvq_nodes.core.estimation import device_measurement
from pvq_nodes.core.lockstep import PHASE_DEVICES
from pvq_nodes.core.profiles import Profile
from pvq_nodes.core.security_events import KIND_BREAKER_REFUSED
from pvq_nodes.ros import topics
from pvq_nodes.ros.auth_params import declare_meter_auth
from pvq_nodes.ros.convert import (NS_PER_S, BreakerActionError, BusVoltageReader, breaker_action_from_msg,
                                   load_meter_msg, power_injection_msg)
from pvq_nodes.ros.lockstep import PacedNode
from pvq_nodes.ros.node_main import run_node
from pvq_nodes.ros.params import (config_error, declare_bool, declare_bool_array, declare_double,
                                  declare_double_array, declare_int, declare_measurement_noise, declare_string,
                                  declare_string_array, profile_from_params, require_same_length)
from pvq_nodes.ros.qos import STATE_QOS, TELEMETRY_QOS, lean_publisher_events, reliable, with_deadline
from pvq_nodes.ros.security_events import security_reporter
from pvq_nodes.ros.telemetry_wire import TelemetryEncoder, sign_meter_msg

NODE_NAME = "meter"


class LoadMeterNode(PacedNode):
    """The breakers and meter of one load bus."""

    def __init__(self, **node_kwargs: object) -> None:
        super().__init__(NODE_NAME, phases=(PHASE_DEVICES,), **node_kwargs)
        self._bus = declare_int(self, "bus", 0, "case-file bus number of the load", min_value=1)
        self._read_v_pu = BusVoltageReader(self._bus)
        telemetry_period_s = declare_double(self, "telemetry_period_s", 0.02, "telemetry period in sim time, s",
                                            min_value=0.0, min_exclusive=True, max_value=3600.0)
        report_period_s = declare_double(self, "report_period_s", math.nan, "how often the meter reports to SCADA, "
                                         "sim s: a whole multiple of telemetry_period_s (NaN: telemetry_period_s)",
                                         min_value=0.0, min_exclusive=True, max_value=86400.0, allow_nan=True)
        report_period_s = telemetry_period_s if math.isnan(report_period_s) else report_period_s
        self._report_every = int(round(report_period_s / telemetry_period_s))
        if self._report_every < 1 or abs(self._report_every * telemetry_period_s - report_period_s) > \
                1e-6 * report_period_s:
            raise config_error(self, "report_period_s", f"{report_period_s:g} s is not a whole multiple of "
                                                        f"telemetry_period_s = {telemetry_period_s:g} s")
        self._ticks = 0                              # telemetry periods so far
        self._panel = self._panel_from_params()
        self._constant = self._constant_load_from_params(needed=not self._panel.names)
        self._profile = self._profile_from_params()

        lease_s = declare_double(self, "liveliness_lease_s", 0.0,
                                 "liveliness lease offered by the telemetry writer, wall s (0 = none)",
                                 min_value=0.0, max_value=3600.0)
        rtf = declare_double(self, "real_time_factor", 1.0, "sim seconds per wall second of the run (the offered "
                             "deadline is telemetry_period_s divided by it)", min_value=1e-6, max_value=1e6)

        self._signer, self._authority, self._require_auth = declare_meter_auth(self, meter_device(self._bus))
        restrict = declare_bool(self, "restrict_operators", False,
                                "only the operators of breaker_operators may operate these breakers (false: "
                                "every operator of the keystore)")
        allowed = declare_string_array(self, "breaker_operators", "the operators who may operate these breakers, "
                                                                  "with restrict_operators")
        self._operators = frozenset(allowed) if restrict else None
        self._security = security_reporter(self)
        self._v_pu = math.nan
        self._samples_published = 0                 # the next telemetry's sequence number
        self._noise = declare_measurement_noise(self)   # estimation.noise_at: devices (None: exact telemetry)
        telemetry_qos = (reliable(TELEMETRY_QOS) if self.lockstep else
                         with_deadline(TELEMETRY_QOS, report_period_s / rtf, lease_s if lease_s > 0.0 else None))
        self._telemetry_pub = self.create_publisher(LoadMeterTelemetry, topics.meter_telemetry(self._bus),
                                                    telemetry_qos, event_callbacks=lean_publisher_events())
        self._telemetry_encoder = TelemetryEncoder(LoadMeterTelemetry)
        self._injections = self.physics.injections()
        self.physics.subscribe(FeederState, topics.GRID_STATE, self.on_grid_state, STATE_QOS, phase=PHASE_DEVICES)
        self._service = self.create_service(OperateBreaker, topics.breaker_service(self._bus),
                                            self.on_operate_breaker)
        self.telemetry_timer = self.create_timer(telemetry_period_s, self.on_telemetry_timer)
        if self._panel.names:
            self.get_logger().info(f"meter at bus {self._bus}: {self._panel!r}")
        else:
            what = (f"a profile of {len(self._profile[0].t_s)} breakpoints from " if self._profile is not None
                    else "constant load ")
            self.get_logger().info(f"meter at bus {self._bus}: {what}{self._constant[0]:g} MW "
                                   f"{self._constant[1]:+g} Mvar")
        if self._report_every > 1:
            self.get_logger().info(f"meter at bus {self._bus} reports to SCADA every {report_period_s:g} s (every "
                                   f"{self._report_every} telemetry periods)")

    # ----- set-up -----------------------------------------------------------------------------------
    def _panel_from_params(self) -> BreakerPanel:
        names = declare_string_array(self, "breaker_names", "breaker of each load branch")
        p_mw = declare_double_array(self, "breaker_p_mw", "real power of each branch, MW (load convention)")
        q_mvar = declare_double_array(self, "breaker_q_mvar",
                                      "reactive power of each branch, Mvar (positive inductive)")
        closed = declare_bool_array(self, "breaker_closed", "initial state of each breaker (true = closed)")
        at_s = declare_double_array(self, "schedule_at_s", "sim time of each scheduled operation, s",
                                    min_value=0.0)
        sched_breaker = declare_string_array(self, "schedule_breaker", "breaker of each scheduled operation")
        sched_action = declare_string_array(self, "schedule_action", "open or close, per scheduled operation")
        interlocks = declare_string_array(self, "breaker_interlocks",
                                          "groups of breakers of which at most one may be closed, each as "
                                          "comma-separated names, e.g. BRK4a,BRK4b")
        require_same_length(self, "breaker_names", {"breaker_names": len(names), "breaker_p_mw": len(p_mw),
                                              "breaker_q_mvar": len(q_mvar), "breaker_closed": len(closed)})
        require_same_length(self, "schedule_at_s", {"schedule_at_s": len(at_s),
                                                    "schedule_breaker": len(sched_breaker),
                                              "schedule_action": len(sched_action)})
        try:
            branches = [LoadBranch(n, p, q, c) for n, p, q, c in zip(names, p_mw, q_mvar, closed)]
        except BreakerError as exc:
            raise config_error(self, "breaker_names", str(exc)) from None
        schedule = []
        for k, (t, name, action) in enumerate(zip(at_s, sched_breaker, sched_action)):
            try:
                schedule.append(ScheduledOperation(t, name, BreakerAction.parse(action)))
            except ValueError as exc:
                raise config_error(self, "schedule_action", f"element [{k}]: {exc}") from None
        groups = [tuple(name.strip() for name in group.split(",")) for group in interlocks]
        try:
            return BreakerPanel(branches, schedule, groups)
        except BreakerError as exc:
            which = ("breaker_interlocks" if "interlock" in str(exc) else
                     "schedule_breaker" if "schedule" in str(exc) else "breaker_names")
            raise config_error(self, which, str(exc)) from None

    def _profile_from_params(self) -> tuple[Profile, Profile] | None:
        """The P and Q profiles a bus without breakers follows instead of its constant load (None: none given)."""
        p_t = declare_double_array(self, "profile_p_t_s", "breakpoint times of the load's P profile, s")
        p_v = declare_double_array(self, "profile_p_mw", "load P at the breakpoints, MW (load convention)")
        q_t = declare_double_array(self, "profile_q_t_s", "breakpoint times of the load's Q profile, s")
        q_v = declare_double_array(self, "profile_q_mvar", "load Q at the breakpoints, Mvar (load convention)")
        if not (p_v or q_v):
            return None
        if self._panel.names:
            raise config_error(self, "profile_p_mw", "a bus with breakers follows its branches, not a profile")
        return (profile_from_params(self, "profile_p_t_s", p_t, "profile_p_mw", p_v),
                profile_from_params(self, "profile_q_t_s", q_t, "profile_q_mvar", q_v))

    def _constant_load_from_params(self, needed: bool) -> tuple[float, float]:
        """``(p_mw, q_mvar)`` of the constant load; the case file is read only when it is ``needed``."""
        network = declare_string(self, "network", "", "case file (path or shipped name) giving the default load")
        p_mw = declare_double(self, "p_mw", math.nan,
                              "constant load without breakers, MW (NaN: the case file's load at the bus)",
                              allow_nan=True)
        q_mvar = declare_double(self, "q_mvar", math.nan,
                                "constant load without breakers, Mvar (NaN: the case file's load at the bus)",
                                allow_nan=True)
        if not needed:
            return 0.0, 0.0
        if math.isnan(p_mw) or math.isnan(q_mvar):
            if not network:
                missing = "p_mw" if math.isnan(p_mw) else "q_mvar"
                raise config_error(self, missing, f"not set, and no 'network' to take the case-file load of bus "
                                                  f"{self._bus} from (or give breaker_names)")
            try:
                case = read_case(network)
                bus = case.buses[case.bus_index(self._bus)]
            except (ValueError, OSError) as exc:
                raise config_error(self, "network", str(exc)) from None
            except KeyError as exc:
                raise config_error(self, "bus", str(exc.args[0])) from None
            p_mw = bus.p_load_mw if math.isnan(p_mw) else p_mw
            q_mvar = bus.q_load_mvar if math.isnan(q_mvar) else q_mvar
        return p_mw, q_mvar

    # ----- callbacks --------------------------------------------------------------------------------
    def on_grid_state(self, msg: FeederState) -> None:
        """Take this bus's voltage magnitude from the feeder state."""
        v_pu = self._read_v_pu(msg)
        if v_pu is not None:
            self._v_pu = v_pu

    def on_telemetry_timer(self) -> None:
        """Apply the scheduled operations due, publish the load drawn and, when a report is due, the telemetry."""
        now_s = self.get_clock().now().nanoseconds / NS_PER_S
        for op in self._panel.advance(now_s):
            self.get_logger().info(f"t = {now_s:.3f} s: scheduled {op.action.value} of {op.breaker} "
                                   f"(due at {op.at_s:g} s)")
        self._ticks += 1
        self.publish_telemetry(report=self._ticks == 1 or self._ticks % self._report_every == 0)

    def on_operate_breaker(self, request: OperateBreaker.Request,
                           response: OperateBreaker.Response) -> OperateBreaker.Response:
        """Open or close one breaker now, when the request is an operator's (with a keystore) and no interlock
        forbids it; log who asked; publish telemetry at once if the state changed."""
        now_s = self.get_clock().now().nanoseconds / NS_PER_S
        self._panel.advance(now_s)
        refusal = self._refusal(request, now_s)
        who = f"operator {request.operator_name}" if request.operator_name else "an unnamed caller"
        if refusal is not None:
            response.success, response.reason = False, f"refused: {refusal}"
            response.closed = request.breaker in self._panel.names and self._panel.is_closed(request.breaker)
            self.get_logger().warning(f"t = {now_s:.3f} s: operate_breaker {request.breaker} from {who} refused: "
                                      f"{refusal}")
            self._security.report(KIND_BREAKER_REFUSED, topics.breaker_service(self._bus),
                                  f"{who}: {refusal}", log=False)
            return response
        try:
            action = breaker_action_from_msg(request.action)
        except BreakerActionError as exc:
            response.success = False
            response.reason = str(exc)
            response.closed = self._panel.is_closed(request.breaker) if request.breaker in self._panel.names \
                else False
            return response
        before = self._panel.closed
        result = self._panel.operate(request.breaker, action)
        response.success = result.success
        response.reason = result.reason
        response.closed = result.closed
        signed = "signed" if len(request.auth_tag) else "untagged"
        self.get_logger().info(f"t = {now_s:.3f} s: operate_breaker {request.breaker} {action.value} by {who} "
                               f"({signed}): {'ok' if result.success else 'refused'} ({result.reason})")
        if self._panel.closed != before:
            self.publish_telemetry()      # a breaker operation is reported at once, whatever the report period
        return response

    def _refusal(self, request: OperateBreaker.Request, now_s: float) -> str | None:
        """Why the meter does not take ``request`` at ``now_s`` (its tag, operator, time, sequence), or None."""
        authority = self._authority
        if not authority.checks or (not len(request.auth_tag) and not self._require_auth):
            return None                 # no keystore, or the transition mode's untagged request
        issue_ns = int(request.issue_time.sec) * NS_PER_S + int(request.issue_time.nanosec)
        refusal = authority.refusal(BreakerRequest(
            bus=self._bus, breaker=request.breaker, action=int(request.action), operator=request.operator_name,
            sequence=int(request.sequence), issue_time_ns=issue_ns, auth_tag=bytes(request.auth_tag)), now_s)
        if refusal is None and self._operators is not None and request.operator_name not in self._operators:
            allowed = ", ".join(sorted(self._operators)) or "nobody"
            refusal = (f"not permitted: operator {request.operator_name} may not operate the breakers of bus "
                       f"{self._bus} (security.operators: {allowed})")
        return refusal

    def publish_telemetry(self, report: bool = True) -> None:
        """Publish P, Q of the closed branches (or the profile, or the constant load) drawn on the physics plane
        and, with ``report``, as telemetry with the bus voltage and the breakers (the same sequence number)."""
        now = self.get_clock().now()
        stamp = now.to_msg()
        if self._panel.names:
            p_mw, q_mvar = self._panel.p_mw, self._panel.q_mvar
        elif self._profile is not None:
            now_s = now.nanoseconds / NS_PER_S
            p_mw, q_mvar = self._profile[0].value(now_s), self._profile[1].value(now_s)
        else:
            p_mw, q_mvar = self._constant
        if report:
            p_meas, q_meas, v_meas = p_mw, q_mvar, self._v_pu
            if self._noise is not None:      # the meter's own measurement error; the grid draws the exact load
                p_meas, q_meas, v_meas = device_measurement(self._noise, self.get_name(), self._samples_published,
                                                            p_mw, q_mvar, self._v_pu)
            msg = load_meter_msg(
                stamp=stamp, sequence=self._samples_published, bus=self._bus, p_mw=p_meas,
                q_mvar=q_meas, v_pu=v_meas, breaker_names=self._panel.names, breaker_closed=self._panel.closed,
                into=self._telemetry_encoder.blank())
            if self._signer is not None:
                sign_meter_msg(self._signer, msg)
            self._telemetry_pub.publish(self._telemetry_encoder.encode(msg))
        self._injections.put(power_injection_msg(
            stamp=stamp, frame_id=self.get_name(), sequence=self._samples_published,
            bus=self._bus, p_mw=p_mw, q_mvar=q_mvar), load=True)
        self._samples_published += 1


def main(args: list[str] | None = None) -> int:
    """Console script ``load_meter_node``."""
    return run_node(LoadMeterNode, args)


if __name__ == "__main__":
    sys.exit(main())
