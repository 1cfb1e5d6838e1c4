"""A robot behind ROS 2 as an agent's plant (``arm.plant = "ros2"``, docs/plants.md).

At each sample the agent publishes its torque on the effort controller's command
topic, a ``std_msgs/msg/Float64MultiArray`` in the arm's joint order (what
ros2_control's ``effort_controllers/JointGroupEffortController``, a forward command
controller, takes), and takes the next ``sensor_msgs/msg/JointState`` of
``joint_states`` that arrives after it, its joints matched by name (what
``joint_state_broadcaster`` publishes, in its own order). The robot sets the pace:
the agent waits for the robot's next state, as a hardware adapter waits for the
next period.

Every trial starts from the aligned state (ALGORITHM.md, A3). At sample 0 the agent
publishes that state on the ``start`` topic (a ``JointState``: the joint names, the
start q and q') and waits until the robot's joint_states are there, within
``start_tolerance`` rad: a lab's node takes the arm there (or a simulator resets),
then the trial runs.

The agent asks for the start before the trial starts (:meth:`Ros2Plant.prepare`: before
it joins the team, and after each trial), so that the way there does not count against
the neighbours' wait for its first state; at sample 0 one fresh state must say the
robot is still there.

A robot that does not answer within ``timeout`` (``start_timeout`` at the start), a
JointState without the arm's joints, or one whose lists disagree in length, raises
:class:`Ros2PlantError` naming the topic and the fix: the trial ends for the team
as an ``error``, and learning goes on from the samples that were run.

rclpy runs in a context of its own (no signal handlers: the agent keeps its own),
in the agent's thread, with no executor: the plant waits on the subscription's wait
set and takes its messages itself (rclpy's own executor costs 270 us a call here,
against 5 us to take a message; benchmarks/ros2_plant.py).
"""

from __future__ import annotations

import math
import time

import numpy as np

from ..errors import DilicError

MISSING = ("arm.plant = \"ros2\" needs ROS 2's Python client on the agent's host: pip install 'dilic[ros2]' "
           "(from a clone: make install), or source a ROS 2 installation that has rclpy, sensor_msgs and std_msgs")

RESEND = 0.25  # [s] between requests of the start state


class Ros2PlantError(DilicError):
    """The robot behind ROS 2 did not answer as the plant must (the trial ends as an error)."""


def _rclpy():
    try:
        import rclpy
        import sensor_msgs.msg  # noqa: F401
        import std_msgs.msg  # noqa: F401
    except ImportError:
        raise DilicError(MISSING) from None
    return rclpy


class Ros2Plant:
    """One arm behind ROS 2, driven one sample at a time (the :class:`dilic.agents.core.arms.Plant`
    protocol). ``topics`` is the arm slice's :class:`dilic.protocol.messages.Ros2Slice`."""

    def __init__(self, topics, joints: tuple[str, ...], dt: float, agent: int) -> None:
        rclpy = _rclpy()
        from rclpy.impl.implementation_singleton import rclpy_implementation
        from rclpy.parameter import Parameter
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        from rclpy.signals import SignalHandlerOptions
        from sensor_msgs.msg import JointState
        from std_msgs.msg import Float64MultiArray

        self.n, self.joints, self.topics = len(joints), tuple(joints), topics  # dt: the robot's pace sets it
        self.timeout, self.start_timeout, self.tolerance = topics.timeout, topics.start_timeout, topics.start_tolerance
        self.context = rclpy.Context()
        rclpy.init(context=self.context, signal_handler_options=SignalHandlerOptions.NO)
        overrides = [Parameter("use_sim_time", Parameter.Type.BOOL, True)] if topics.use_sim_time else []
        self.node = rclpy.create_node(f"dilic_agent_{agent}", context=self.context, namespace=topics.namespace or None,
                                      parameter_overrides=overrides, start_parameter_services=False,
                                      enable_rosout=False)
        qos = QoSProfile(depth=10, reliability=(ReliabilityPolicy.BEST_EFFORT if topics.reliability == "best_effort"
                                                else ReliabilityPolicy.RELIABLE))
        self._command = self.node.create_publisher(Float64MultiArray, topics.command, qos)
        self._start = self.node.create_publisher(JointState, topics.start, qos)
        self._sub = self.node.create_subscription(JointState, topics.state, self._take, qos)
        self.command_topic = self._command.topic_name
        self.state_topic = self._sub.topic_name
        self.start_topic = self._start.topic_name
        # the subscription's wait set: one subscription, no guard, timer, client, service or event
        self._wait_set = rclpy_implementation.WaitSet(1, 0, 0, 0, 0, 0, self.context.handle)
        self._msg = Float64MultiArray()
        self._start_msg = JointState(name=list(joints))
        self._received = 0
        self._names: list[str] | None = None
        self._index: np.ndarray | None = None
        self._q, self._qd = np.zeros(self.n), np.zeros(self.n)
        self._bad: str | None = None
        self._prepared = False  # the robot reached the start in a prepare since the last trial

    # a JointState taken: the latest state, in the arm's joint order

    def _take(self, msg) -> None:
        self._received += 1
        names = list(msg.name)
        if names != self._names:
            missing = [j for j in self.joints if j not in names]
            if missing:
                self._bad = (f"the JointState on {self.state_topic} has no joint {missing} of the arm (it has "
                             f"{names}): publish the arm's joints {list(self.joints)}, or set arm.joints to the "
                             f"robot's names")
                self._names = None
                return
            self._names = names
            self._index = np.array([names.index(j) for j in self.joints])
        m = len(names)
        if len(msg.position) != m or len(msg.velocity) != m:
            self._bad = (f"the JointState on {self.state_topic} has {m} names, {len(msg.position)} positions and "
                         f"{len(msg.velocity)} velocities: a robot's joint_states must give q and q' of every joint "
                         f"it names (joint_state_broadcaster does)")
            return
        pos, vel = np.asarray(msg.position), np.asarray(msg.velocity)
        self._q[:] = pos[self._index]
        self._qd[:] = vel[self._index]
        self._bad = None

    def _drain(self) -> None:
        """Take what has already arrived (the latest state wins): the state waited for is
        the next one after this."""
        handle = self._sub.handle
        while (got := handle.take_message(self._sub.msg_type, False)) is not None:
            self._take(got[0])

    def _wait(self, timeout: float) -> None:
        """Until a message is there to take, at most ``timeout`` s."""
        ws = self._wait_set
        ws.clear_entities()
        ws.add_subscription(self._sub.handle)
        ws.wait(max(int(timeout * 1e9), 0))

    def _silence(self, timeout: float, what: str) -> str:
        return (f"no sensor_msgs/JointState on {self.state_topic} within {timeout:g} s after {what}: is the robot "
                f"(its joint_state_broadcaster and effort controller) running, in this ROS_DOMAIN_ID, under "
                f"namespace {self.topics.namespace or '/'!r}? (arm.ros2: namespace, state, command, timeout)")

    def _next_state(self, timeout: float, what: str) -> None:
        """Wait for one JointState that arrives after now (at most ``timeout`` s)."""
        before = self._received
        deadline = time.monotonic() + timeout
        while True:
            self._drain()
            if self._received != before:
                break
            left = deadline - time.monotonic()
            if left <= 0:
                raise Ros2PlantError(self._silence(timeout, what))
            self._wait(left)
        if self._bad:
            raise Ros2PlantError(self._bad)

    def prepare(self, q: np.ndarray, qd: np.ndarray) -> None:
        """Bring the robot to the next trial's start before that trial starts (the agent
        calls this before it joins the team and after each trial, before its report), so
        that the way there does not count against the neighbours' wait for this agent's
        first state. A robot that does not get there raises; the agent's Stepper keeps
        the error and ends the next trial at sample 0 with it, at once."""
        self._prepared = False
        self._to_start(q, qd, self.start_timeout)
        self._prepared = True

    def _to_start(self, q: np.ndarray, qd: np.ndarray, timeout: float) -> None:
        """Ask for the trial's start state, again every RESEND s (a subscriber whose
        discovery completes late gets it), until the robot is there and its effort
        controller takes commands (at most ``timeout`` s)."""
        self._drain()
        self._start_msg.header.stamp = self.node.get_clock().now().to_msg()
        self._start_msg.position = [float(x) for x in q]
        self._start_msg.velocity = [float(x) for x in qd]
        asked = self._received
        what = f"the start state was asked on {self.start_topic}"
        deadline = time.monotonic() + timeout
        sent = -math.inf
        while True:
            now = time.monotonic()
            if now - sent >= RESEND:
                self._start.publish(self._start_msg)
                sent = now
            left = deadline - now
            try:
                self._next_state(max(min(sent + RESEND - now, left), 0.0), what)
            except Ros2PlantError:
                if self._bad:
                    raise
                if time.monotonic() < deadline:
                    continue
                if self._received == asked:
                    raise Ros2PlantError(self._silence(timeout, what)) from None
                far = int(np.argmax(np.abs(self._q - q)))
                raise Ros2PlantError(
                    f"the robot is not at the trial's start within {timeout:g} s: joint "
                    f"{self.joints[far]} at {self._q[far]:.6g} rad, the start is {q[far]:.6g} (tolerance "
                    f"{self.tolerance:g} rad); bring the arm to the start published on {self.start_topic} "
                    f"(arm.ros2: start_timeout, start_tolerance)") from None
            if float(np.max(np.abs(self._q - q))) > self.tolerance:
                continue
            if self._command.get_subscription_count() > 0:
                return
            if time.monotonic() > deadline:
                raise Ros2PlantError(f"nothing takes commands on {self.command_topic} within {timeout:g} "
                                     f"s: load and activate the robot's effort controller (docs/plants.md)")
            time.sleep(0.01)

    def step(self, s: int, q: np.ndarray, qd: np.ndarray, tau: np.ndarray, qn: np.ndarray, qdn: np.ndarray) -> None:
        wait = self.timeout
        if s == 0:
            prepared, self._prepared = self._prepared, False
            # prepared: the robot is there, one fresh state says it still is
            wait = self.timeout if prepared else max(self.timeout, self.start_timeout)
            self._to_start(q, qd, wait)
        if not all(math.isfinite(x) for x in tau):
            raise Ros2PlantError(f"the torque of sample {s} is not finite: not sent on {self.command_topic}")
        self._drain()
        self._msg.data = [float(x) for x in tau]
        self._command.publish(self._msg)
        self._next_state(wait, f"the torque of sample {s} was sent on {self.command_topic}")
        qn[:] = self._q
        qdn[:] = self._qd

    def close(self) -> None:
        """The node and its context go (the robot keeps its controllers' last command)."""
        try:
            self.node.destroy_node()
        finally:
            if self.context.ok():
                self.context.shutdown()
