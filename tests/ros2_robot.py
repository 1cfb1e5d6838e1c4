"""A robot behind ROS 2 of the tests' own (rclpy), for tests/test_ros2_plant.py: what a
ros2_control simulator offers an agent with arm.plant = "ros2", stepped once per command.

    python tests/ros2_robot.py EXPERIMENT.toml AGENT [--names reversed|wrong] [--short] [--mute-at K]
                                [--settle S]

It builds agent AGENT's arm from the experiment as the coordinator slices it, and its
built-in model plant (the same RK4 and the same net external torque tables as
plant = "model"). On the agent's start topic (a JointState) it resets to the state
given and publishes it on joint_states; on each Float64MultiArray of the effort
command topic it steps the plant once from its own state and publishes the next one.
Its joint_states name the joints in reverse order and add a gripper's, as a
joint_state_broadcaster may (``--names wrong``: other names; ``--short``: one velocity
too few; ``--mute-at K``: the K-th command of the run gets no answer, as from a robot
that stalls once; ``--settle S``: it is at a requested start S s after the request, and
publishes nothing before, as an arm on its way there; at once if it is there already). Prints "ready" once its topics
exist, and runs until it is ended (SIGTERM).
"""

import sys
import time

import numpy as np
import rclpy
from rclpy.impl.implementation_singleton import rclpy_implementation
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

from dilic.agents import config
from dilic.agents.core import arms, tables
from dilic.agents.services.coordinator import agent_slice


def main() -> None:
    path, agent = sys.argv[1], int(sys.argv[2])
    names_mode = sys.argv[sys.argv.index("--names") + 1] if "--names" in sys.argv else "reversed"
    short = "--short" in sys.argv
    mute_at = int(sys.argv[sys.argv.index("--mute-at") + 1]) if "--mute-at" in sys.argv else 0
    settle = float(sys.argv[sys.argv.index("--settle") + 1]) if "--settle" in sys.argv else 0.0
    exp = config.load(path)
    c = agent_slice(exp, agent)
    tb = tables.build(c)
    model, plant = arms.build(c.arm, c.dt, tb.tab)  # plant = "ros2": the model's plant, built here
    topics = c.arm.ros2
    n = model.n
    joints = list(model.joints) if names_mode != "wrong" else [f"other_{j}" for j in range(n)]
    published = joints[::-1] + ["gripper_finger_joint"]  # another order, and a joint the arm has not

    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)  # SIGTERM ends it at once
    node = rclpy.create_node(f"test_robot_{agent}", namespace=topics.namespace or None)
    qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
    pub = node.create_publisher(JointState, topics.state, qos)
    state = {"q": np.zeros(n), "qd": np.zeros(n), "s": 0, "start": None, "commands": 0, "arrive": None}

    def publish() -> None:
        msg = JointState(name=published)
        msg.header.stamp = node.get_clock().now().to_msg()
        q, qd = list(state["q"][::-1]) + [0.0], list(state["qd"][::-1]) + [0.0]
        msg.position, msg.velocity = q, (qd[:-1] if short else qd)
        pub.publish(msg)

    def on_start(msg: JointState) -> None:
        stamp = (msg.header.stamp.sec, msg.header.stamp.nanosec)
        if stamp == state["start"] and (state["s"] > 0 or state["arrive"] is not None):
            return  # a resent request of a trial already running, or of a start it is on its way to
        q, qd = np.array(msg.position, dtype=float), np.array(msg.velocity, dtype=float)
        there = np.array_equal(q, state["q"]) and np.array_equal(qd, state["qd"])
        state["start"], state["s"], state["q"], state["qd"] = stamp, 0, q, qd
        if settle > 0 and not there:
            state["arrive"] = time.monotonic() + settle  # on its way
        else:
            publish()

    def on_command(msg: Float64MultiArray) -> None:
        state["commands"] += 1
        if state["commands"] == mute_at:
            return
        tau = np.array(msg.data, dtype=float)
        qn, qdn = np.zeros(n), np.zeros(n)
        plant.step(state["s"], state["q"], state["qd"], tau, qn, qdn)
        state["q"], state["qd"], state["s"] = qn, qdn, state["s"] + 1
        publish()

    start_sub = node.create_subscription(JointState, topics.start, on_start, qos)
    command_sub = node.create_subscription(Float64MultiArray, topics.command, on_command, qos)
    # no executor (270 us a call here): the node waits on its two subscriptions and takes their messages
    ws = rclpy_implementation.WaitSet(2, 0, 0, 0, 0, 0, node.context.handle)
    print("ready", flush=True)
    while True:
        ws.clear_entities()
        ws.add_subscription(start_sub.handle)
        ws.add_subscription(command_sub.handle)
        arrive = state["arrive"]
        ws.wait(-1 if arrive is None else max(int((arrive - time.monotonic()) * 1e9), 0))
        if arrive is not None and time.monotonic() >= arrive:
            state["arrive"] = None
            publish()  # there
        for sub, on in ((start_sub, on_start), (command_sub, on_command)):
            while (got := sub.handle.take_message(sub.msg_type, False)) is not None:
                on(got[0])


if __name__ == "__main__":
    main()
