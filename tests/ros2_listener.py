"""A ROS 2 node of its own (rclpy), for tests/test_ros2_bridge.py: subscribes to the
given topics (TOPIC=TYPE, e.g. /dilic/paper/agent_1/joint_states=sensor_msgs/msg/JointState)
reliable and transient-local, prints "ready", and when its stdin closes takes what is
still in its readers' caches, then writes what it received, in the order it came, to
OUT as JSON lines."""

import importlib
import json
import sys
import threading
import time

import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy


def plain(msg) -> dict:
    out = {}
    for field in msg.get_fields_and_field_types():
        v = getattr(msg, field)
        if hasattr(v, "get_fields_and_field_types"):
            v = plain(v)
        elif not isinstance(v, (str, int, float, bool)):
            v = list(v)
        out[field] = v
    return out


def main() -> None:
    out, topics = sys.argv[1], sys.argv[2:]
    rclpy.init()
    node = Node("dilic_test_listener")
    qos = QoSProfile(depth=10000, history=HistoryPolicy.KEEP_LAST, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)
    got = []
    for spec in topics:
        topic, msgtype = spec.split("=")
        package, kind, name = msgtype.split("/")
        cls = getattr(importlib.import_module(f"{package}.{kind}"), name)
        node.create_subscription(cls, topic, lambda m, t=topic: got.append({"topic": t, **plain(m)}), qos)
    ex = SingleThreadedExecutor()
    ex.add_node(node)
    done = threading.Event()
    threading.Thread(target=lambda: (sys.stdin.read(), done.set()), daemon=True).start()
    print("ready", flush=True)
    while not done.is_set():
        ex.spin_once(timeout_sec=0.05)
    # What the bridge waited to have acknowledged is in the reader's cache, not yet
    # taken: take it until nothing more comes (1 s quiet, at most 10 s).
    quiet_until, deadline = time.monotonic() + 1.0, time.monotonic() + 10.0
    while time.monotonic() < min(quiet_until, deadline):
        n = len(got)
        ex.spin_once(timeout_sec=0.05)
        if len(got) != n:
            quiet_until = time.monotonic() + 1.0
    with open(out, "w") as f:
        for g in got:
            f.write(json.dumps(g) + "\n")
    node.destroy_node()
    rclpy.shutdown()


if __name__ == "__main__":
    main()
