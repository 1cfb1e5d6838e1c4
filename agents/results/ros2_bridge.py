"""The team live in ROS 2 tools (`dilic ros2`): what the ``ros2`` recording profile
writes (:mod:`.ros2_profile`: each agent's ``sensor_msgs/msg/JointState`` on the
team's simulated time, every dilic message as ``std_msgs/msg/String``, each trial's
metrics), published instead through rclpy to whoever subscribes: RViz, PlotJuggler,
Foxglove's ROS 2 bridge, ``ros2 topic echo``, a lab's own nodes.

Each topic gets one publisher of its standard type, reliable and transient-local
with the last ``depth`` messages kept, so that a subscriber that comes late (or whose
discovery completes after the first trial began) still gets them, in order. The
messages are the profile's CDR bytes, published as serialized messages: the same
bytes a recording holds. The ROS 2 domain and discovery are the environment's
(``ROS_DOMAIN_ID``, ``ROS_AUTOMATIC_DISCOVERY_RANGE``), as for any ROS 2 node.

rclpy and the message packages are the ``ros2`` extra's (ROS 2 Kilted's wheels on
PyPI); without them :func:`node` says how to install them.
"""

from __future__ import annotations

import importlib
import logging

from ..errors import DilicError

MISSING = ("dilic ros2 needs ROS 2's Python client: pip install 'dilic[ros2]' (from a clone: make install), "
           "or source a ROS 2 installation that has rclpy, sensor_msgs and std_msgs")
log = logging.getLogger(__name__)
DEPTH = 10000  # messages kept per topic for subscribers that come late


def node(name: str):
    """An rclpy node (rclpy initialised here); raises DilicError naming the fix without rclpy."""
    try:
        import rclpy
        from rclpy.node import Node
    except ImportError:
        raise DilicError(MISSING) from None
    if not rclpy.ok():
        rclpy.init()
    return Node(name)


class Publishers:
    """A sink of :class:`.ros2_profile.Ros2Channels`: one rclpy publisher per topic."""

    def __init__(self, ros_node, depth: int = DEPTH) -> None:
        from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

        self.node = ros_node
        self.qos = QoSProfile(depth=depth, history=HistoryPolicy.KEEP_LAST, reliability=ReliabilityPolicy.RELIABLE,
                              durability=DurabilityPolicy.TRANSIENT_LOCAL)
        self._pubs: dict[str, object] = {}
        self.published = 0

    def write(self, store, ros_topic: str, msgtype: str, msg, time_ns: int, sequence: int,
              metadata: dict[str, str] | None = None) -> None:
        pub = self._pubs.get(ros_topic)
        if pub is None:
            package, kind, name = msgtype.split("/")  # e.g. sensor_msgs/msg/JointState
            cls = getattr(importlib.import_module(f"{package}.{kind}"), name)
            pub = self._pubs[ros_topic] = self.node.create_publisher(cls, ros_topic, self.qos)
        pub.publish(bytes(store.serialize_cdr(msg, msgtype)))
        self.published += 1

    def close(self, timeout: float = 5.0) -> None:
        """Once every matched subscriber has acknowledged what was published (at most
        ``timeout`` s per topic), the publishers go."""
        from rclpy.duration import Duration

        for topic, pub in self._pubs.items():
            if not pub.wait_for_all_acked(Duration(seconds=timeout)):
                log.warning("%s: not every subscriber acknowledged what was published within %g s; "
                            "the rest may not reach it", topic, timeout)
            self.node.destroy_publisher(pub)
        self._pubs.clear()
