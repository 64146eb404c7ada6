"""One end of tests/ros/test_netns.py's DDS traffic, on several DDS domains at once (one rclpy Context each).

``python netns_peer.py host PERIOD_S D1,D2,...``: on each domain publish Int64 0, 1, 2, ... on /netns/up every
PERIOD_S and echo /netns/down to /netns/echo. ``... root PERIOD_S D1,...``: on each domain print
"<topic> <domain> <monotonic_s> <value>" per /netns/up and /netns/echo sample, publish a counter on
/netns/down. All BEST_EFFORT. A second Context per process is what a pvq node does for its physics plane.
"""

import os
import sys
import threading
import time

import rclpy
from rclpy.context import Context
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from std_msgs.msg import Int64

QOS = QoSProfile(depth=100, reliability=ReliabilityPolicy.BEST_EFFORT)


def printer(topic: str, domain: int):
    """One write(2) per line: the executors of the domains run in threads of their own."""
    return lambda msg: os.write(1, f"{topic} {domain} {time.monotonic()} {msg.data}\n".encode())


def build(role: str, period_s: float, domain: int) -> tuple[Context, SingleThreadedExecutor]:
    context = Context()
    rclpy.init(context=context, domain_id=domain)
    node = Node(f"netns_{role}_d{domain}", context=context)
    if role == "host":
        out = node.create_publisher(Int64, "/netns/up", QOS)
        echo = node.create_publisher(Int64, "/netns/echo", QOS)
        node.create_subscription(Int64, "/netns/down", echo.publish, QOS)
    else:
        out = node.create_publisher(Int64, "/netns/down", QOS)
        node.create_subscription(Int64, "/netns/up", printer("up", domain), QOS)
        node.create_subscription(Int64, "/netns/echo", printer("echo", domain), QOS)
    count = [0]

    def tick() -> None:
        out.publish(Int64(data=count[0]))
        count[0] += 1

    node.create_timer(period_s, tick)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    return context, executor


def spin(executor: SingleThreadedExecutor) -> None:
    try:
        executor.spin()
    except ExternalShutdownException:
        pass


def main() -> None:
    role, period_s, domains = sys.argv[1], float(sys.argv[2]), [int(d) for d in sys.argv[3].split(",")]
    ends = [build(role, period_s, domain) for domain in domains]
    threads = [threading.Thread(target=spin, args=(executor,), daemon=True) for _, executor in ends]
    for thread in threads:
        thread.start()
    print(role.upper(), "UP", flush=True)
    try:
        while all(thread.is_alive() for thread in threads):
            threads[0].join(0.2)
    except KeyboardInterrupt:
        pass
    finally:
        for context, executor in ends:
            context.try_shutdown()
        for thread in threads:
            thread.join(5.0)


if __name__ == "__main__":
    main()
