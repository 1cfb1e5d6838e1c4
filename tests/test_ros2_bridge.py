"""`dilic ros2`: the team live in ROS 2 tools (issue 21 item 2). A ROS 2 node of its
own, in a process of its own (tests/ros2_listener.py, rclpy), receives what the bridge
publishes beside a running team: each agent's JointState for every sample, in order,
on the team's simulated time, with the run's numbers (effort: the torque held up to
that sample); and each trial's metrics."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from dilic.agents import results

from .conftest import SHORT
from .procs import free_ports, read_line, wait_until

pytestmark = pytest.mark.integration

LISTENER = Path(__file__).parent / "ros2_listener.py"
SLOW_BRIDGE = Path(__file__).parent / "slow_ros2.py"


def test_a_ros2_node_receives_the_teams_joint_states_and_metrics_in_order(ros_domain, procs, tmp_path):
    topics = [f"/dilic/paper/agent_{i}/joint_states=sensor_msgs/msg/JointState" for i in (1, 2)]
    topics += ["/dilic/paper/agent_2/metrics/gamma_rms=std_msgs/msg/Float64",
               "/dilic/paper/trial/start=std_msgs/msg/String"]
    got = tmp_path / "got.jsonl"
    listener = subprocess.Popen([sys.executable, str(LISTENER), str(got), *topics], stdin=subprocess.PIPE,
                                stdout=subprocess.PIPE, text=True)
    try:
        assert read_line(listener, 60, "the ROS 2 listener").strip() == "ready"
        port, *listen = free_ports(3)
        args = ["--iterations", "2", "--dt", "0.002", *SHORT]
        co = procs.start("coordinator", *args, "--no-plots", "--trial-dtype", "float64", "--listen",
                         f"tcp/127.0.0.1:{port}", "--out", str(tmp_path / "run"), name="coordinator")
        # with the coordinator's experiment: the metrics too
        # a bridge slower than the team (rclpy's publish under load): it still gets every
        # agent's last report, though the agents close their sessions soon after the end
        bridge = procs.start("ros2", *args, "--connect", f"tcp/127.0.0.1:{port}", name="bridge",
                             program=[sys.executable, str(SLOW_BRIDGE)])
        wait_until(lambda: "the coordinator of 'paper' is reached" in procs.log(bridge), 30,
                   "the bridge to reach the team")
        agents = [procs.start("agent", "--id", str(i), "--connect", f"tcp/127.0.0.1:{port}",
                              "--listen", f"tcp/127.0.0.1:{own}", name=f"agent{i}") for i, own in zip((1, 2), listen)]
        assert procs.wait(co, 180) == 0, procs.log(co)
        # it ends at the experiment's end, once the listener has acknowledged every message
        assert procs.wait(bridge, 60) == 0, procs.log(bridge)
        for a in agents:
            procs.wait(a, 20)
    finally:
        listener.stdin.close()
        try:
            listener.wait(timeout=30)
        finally:
            if listener.poll() is None:
                listener.kill()
                listener.wait()
    lines = [json.loads(line) for line in got.read_text().splitlines()]
    run = results.read(tmp_path / "run")
    dt, S = run.experiment.dt, run.experiment.samples
    for i in (1, 2):
        states = [m for m in lines if m["topic"] == f"/dilic/paper/agent_{i}/joint_states"]
        stamps = [m["header"]["stamp"]["sec"] * 10**9 + m["header"]["stamp"]["nanosec"] for m in states]
        assert stamps == sorted(stamps) and len(set(stamps)) == len(stamps), f"agent {i}: not in order"
        assert {tuple(m["name"]) for m in states} == {("joint1", "joint2")}
        want_q, want_t, want_effort = [], [], []
        for k in (1, 2):
            q, tau = run.trial(k)[f"agent{i}/q"], run.trial(k)[f"agent{i}/tau"]
            want_q.append(q)
            want_t.append(np.round(((k - 1) * S + np.arange(len(q))) * dt * 1e9).astype(np.int64))
            want_effort += [[]] + tau[:-1].tolist()  # the torque held up to each state; none at sample 0
        np.testing.assert_array_equal(np.array([m["position"] for m in states]), np.concatenate(want_q))
        assert [m["effort"] for m in states] == want_effort, f"agent {i}: effort is not tau"
        np.testing.assert_array_equal(np.array(stamps), np.concatenate(want_t))
    rms = [m["data"] for m in lines if m["topic"] == "/dilic/paper/agent_2/metrics/gamma_rms"]
    rows = [r for r in run.rows if r["agent"] == 2]
    assert rms == [float(r["gamma_rms"]) for r in rows], procs.log(bridge)
    starts = [json.loads(m["data"]) for m in lines if m["topic"] == "/dilic/paper/trial/start"]
    assert [s["iteration"] for s in starts] == [1, 2]
