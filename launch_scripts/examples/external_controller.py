#!/usr/bin/env python3
"""An external controller: a ROS node of your own that commands a pvq run (dispatch.mode external).

    pvq run variable_load --set dispatch.mode=external --set dispatch.controller=half_headroom \\
        --out runs/external &
    launch_scripts/examples/external_controller.py --contract runs/external/controller.json

Every dispatch period (sim time) it gives each inverter a share of the reactive power it has left at its real
power, as its telemetry reports it (``q_available_mvar``), and holds the substation voltage. It waits for the
run's contract file (``pvq run`` writes it before any node starts), joins the run's domain under the
contract's node name, and ends when the run's sim time reaches its duration or the clock stops (with an error
when the clock never starts: a contract of a run that has ended).
docs/controllers.md ("External controllers") is the contract it implements.
"""

import argparse
import os
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
VENV_PYTHON = ROOT / ".venv" / "bin" / "python"


def _arguments() -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--contract", required=True, type=Path, help="the run's controller.json")
    parser.add_argument("--share", type=float, default=0.5, help="share of each plant's Q headroom, 0..1")
    parser.add_argument("--wait", type=float, default=60.0,
                        help="longest wait for the contract file, and then for the run's clock to start, s")
    args = parser.parse_args()
    if not 0.0 <= args.share <= 1.0:
        parser.error(f"--share must be within 0..1, got {args.share}")
    return args


def main() -> int:
    if VENV_PYTHON.exists() and Path(sys.prefix).resolve() != (ROOT / ".venv").resolve():
        os.execv(str(VENV_PYTHON), [str(VENV_PYTHON), str(Path(__file__).resolve()), *sys.argv[1:]])
    args = _arguments()
    deadline = time.monotonic() + args.wait
    while not args.contract.exists():
        if time.monotonic() > deadline:
            print(f"external_controller: no {args.contract} after {args.wait:g} s (is pvq run in dispatch mode "
                  f"external writing there?)", file=sys.stderr)
            return 2
        time.sleep(0.1)

    import rclpy
    from pvq_msgs.msg import InverterTelemetry
    from rclpy.parameter import Parameter

    from pvq_nodes.ros.controller_link import ContractError, ControllerLink, read_contract
    from pvq_nodes.ros.qos import TELEMETRY_QOS

    try:
        contract = read_contract(args.contract)
    except ContractError as exc:
        print(f"external_controller: {exc}", file=sys.stderr)
        return 2
    rclpy.init(domain_id=int(contract["domain_id"]))
    node = rclpy.create_node(contract["controller"],
                             parameter_overrides=[Parameter("use_sim_time", Parameter.Type.BOOL, True)])
    try:
        link = ControllerLink(node, contract)
    except ContractError as exc:
        print(f"external_controller: {exc}", file=sys.stderr)
        return 2
    headroom: dict[int, float] = {}
    for plant in contract["plants"]:
        node.create_subscription(InverterTelemetry, plant["telemetry"],
                                 lambda msg: headroom.__setitem__(int(msg.bus), float(msg.q_available_mvar)),
                                 TELEMETRY_QOS)
    period_s = float(contract["timing"]["period_s"])
    duration_s = float(contract["duration_s"])

    def dispatch() -> None:
        if headroom:
            seq = link.send({bus: args.share * q for bus, q in headroom.items()})
            node.get_logger().info(f"dispatch {seq}: " + ", ".join(f"bus{b} {args.share * q:+.4f} Mvar"
                                                                   for b, q in sorted(headroom.items())))

    node.create_timer(period_s, dispatch)          # on sim time: the run's /clock
    last_t, last_change = -1.0, time.monotonic()
    code = 0
    try:
        while rclpy.ok():
            rclpy.spin_once(node, timeout_sec=0.1)
            t_s = node.get_clock().now().nanoseconds / 1e9
            if t_s != last_t:
                last_t, last_change = t_s, time.monotonic()
            if t_s >= duration_s or (t_s > 0.0 and time.monotonic() - last_change > 5.0):
                break                              # the run is over (or its clock stopped)
            if t_s == 0.0 and time.monotonic() - last_change > args.wait:
                print(f"external_controller: no sim time on /clock of ROS_DOMAIN_ID {contract['domain_id']} "
                      f"after {args.wait:g} s: is the run of {args.contract} still going?", file=sys.stderr)
                code = 1
                break
    except KeyboardInterrupt:
        pass
    node.destroy_node()
    rclpy.try_shutdown()
    return code


if __name__ == "__main__":
    sys.exit(main())
