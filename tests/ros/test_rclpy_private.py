"""pvq_nodes.ros.rclpy_private: every private rclpy name the LeanExecutor relies on is still there.

Fails on an rclpy upgrade that renamed or removed one, with a message naming each missing name.
"""

import pytest

rclpy = pytest.importorskip("rclpy")

from pvq_msgs.srv import OperateBreaker  # noqa: E402
from rclpy.qos import QoSProfile  # noqa: E402
from std_msgs.msg import Int32  # noqa: E402

from pvq_nodes.ros import rclpy_private  # noqa: E402
from pvq_nodes.ros.lean_executor import LeanExecutor  # noqa: E402

pytestmark = pytest.mark.ros


@pytest.fixture
def node(ros_domain):
    """A node of a context of its own with a subscription, a timer and a service."""
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=int(ros_domain["ROS_DOMAIN_ID"]))
    node = rclpy.create_node("_rclpy_private", context=context, start_parameter_services=False)
    node.create_subscription(Int32, "/rclpy_private/x", lambda msg: None, QoSProfile(depth=1))
    node.create_timer(1.0, lambda: None)
    node.create_service(OperateBreaker, "/rclpy_private/srv", lambda request, response: response)
    yield node
    node.destroy_node()
    rclpy.shutdown(context=context)


def test_the_private_rclpy_api_the_lean_executor_uses_is_there(node):
    executor = LeanExecutor(context=node.context)
    executor.add_node(node)
    try:
        rclpy_private.check_private_api(executor, node)     # raises RclpyPrivateApiError naming what is gone
        executor.spin_once(timeout_sec=0.01)                 # and the executor runs on it
    finally:
        executor.shutdown()


def test_the_check_names_what_is_missing(node):
    class Bare:
        """An object without any of the Executor's private names."""

    with pytest.raises(rclpy_private.RclpyPrivateApiError, match=r"rclpy\.executors\.Executor\._sigint_gc"):
        rclpy_private.check_private_api(Bare(), node)
