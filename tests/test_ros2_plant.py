"""arm.plant = "ros2": a robot behind ROS 2 as an agent's plant (issue 21 item 1).

Each robot is a node of the tests' own in a process of its own (tests/ros2_robot.py,
rclpy): it takes the agent's torque on its effort controller's command topic, steps
the built-in model plant once, and publishes joint_states in another joint order
than the arm's, with a joint the arm has not. In lock-step, the run's metrics and
trials are the built-in plant's, byte for byte; a robot that stalls, names other
joints or sends lists of the wrong length ends the trial as an error naming the
topic and the fix, and the next trial runs."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from dilic.agents import config, results
from dilic.agents.services.simulate import simulate

from .procs import wait_until

pytestmark = pytest.mark.integration

ROBOT = Path(__file__).parent / "ros2_robot.py"

TEAM = """name = "ros2plant"
T = 0.25
iterations = 3
trial_length = {{ kind = "fixed" }}

[arm]
{arm}
plant = "ros2"

[arm.ros2]
timeout = {timeout}
start_timeout = {start_timeout}

[[agents]]
id = 1
offset = [0.1, 0.1{more}]

[agents.arm.ros2]
namespace = "/arm1"

[[agents]]
id = 2
offset = [0.2, 0.2{more}]

[agents.arm.ros2]
namespace = "/arm2"
{agent2}"""


def _team(tmp_path: Path, *, three_link: bool = False, timeout: float = 2.0, start_timeout: float = 20.0,
          agent2: str = "") -> Path:
    arm = ""
    if three_link:
        urdf = Path(__file__).parent.parent / "examples" / "arms" / "three_link.urdf"
        arm = f'model = "urdf"\nurdf = "{urdf}"'
    text = TEAM.format(arm=arm, more=", 0.1" if three_link else "", timeout=timeout, start_timeout=start_timeout,
                       agent2=agent2)
    if three_link:  # the example's reference, torques and impedance, for 3 joints
        example = (Path(__file__).parent.parent / "examples" / "three_link.toml").read_text()
        text += "\n" + example[example.index("[reference]"):]
    path = tmp_path / "team.toml"
    path.write_text(text)
    return path


def _robots(procs, path: Path, *flags: str, agents=(1, 2)) -> None:
    started = [procs.start(str(path), str(i), *flags, name=f"robot{i}", program=[sys.executable, str(ROBOT)])
               for i in agents]
    for p in started:
        wait_until(lambda p=p: "ready" in procs.log(p) or p.poll() is not None, 60, "the robot node")
        assert p.poll() is None, procs.log(p)


def _dilic_simulate(procs, path: Path, out: Path, timeout: float = 300, command: str = "simulate") -> tuple[int, str]:
    p = procs.start(command, str(path), "--out", str(out), "--no-plots", "--trial-dtype", "float64", name=command)
    return procs.wait(p, timeout), procs.log(p)


@pytest.mark.parametrize("three_link, command, settle", [(False, "simulate", 0), (True, "simulate", 0),
                                                          (False, "run", 1.5)],
                         ids=["two-link", "urdf-3-link", "two-link-agent-processes-over-zenoh-1.5-s-to-the-start"])
def test_a_robot_behind_ros2_in_lock_step_gives_the_built_in_plants_bytes(ros_domain, procs, tmp_path, three_link,
                                                                          command, settle):
    path = _team(tmp_path, three_link=three_link)
    # run: robots that take 1.5 s to reach each trial's start, more than the 1 s a neighbour
    # waits for an agent's state: the way there is made before the trial starts
    _robots(procs, path, *(("--settle", str(settle)) if settle else ()))
    # simulate: the agents in one process; run: each agent a process of its own, over Zenoh
    rc, log = _dilic_simulate(procs, path, tmp_path / "ros2", command=command)
    assert rc == 0, log
    # the same team on the built-in plant, in this process
    own = _without_ros2(path)
    simulate(experiment=own, out=tmp_path / "own", engine="services", trial_dtype="float64", keep_trials=1)
    ours, theirs = (tmp_path / "ros2" / "metrics.csv").read_text(), (tmp_path / "own" / "metrics.csv").read_text()
    assert ours == theirs
    assert ours.count("complete") == 6
    a, b = results.read(tmp_path / "ros2"), results.read(tmp_path / "own")
    for k in (1, 2, 3):
        ta, tb = a.trial(k), b.trial(k)
        assert sorted(ta) == sorted(tb)
        for key in ta:
            np.testing.assert_array_equal(ta[key], tb[key], err_msg=f"trial {k}: {key}")


def _without_ros2(path: Path) -> config.Experiment:
    text = path.read_text()
    text = text.replace('plant = "ros2"', 'plant = "model"')
    lines = [ln for ln in text.splitlines() if not ln.startswith(("[arm.ros2]", "[agents.arm.ros2]", "timeout",
                                                                    "start_timeout", "namespace"))]
    own = path.with_name("own.toml")
    own.write_text("\n".join(lines) + "\n")
    return config.load(own)


def test_a_robot_that_stalls_ends_the_trial_as_an_error_naming_the_topic_and_learning_goes_on(
        ros_domain, procs, tmp_path):
    path = _team(tmp_path, timeout=0.5)
    # agent 2's robot does not answer the 101st command: sample 100 of trial 1
    _robots(procs, path, "--mute-at", "101", agents=(2,))
    _robots(procs, path, agents=(1,))
    rc, log = _dilic_simulate(procs, path, tmp_path / "run", timeout=120)
    rows = results.read(tmp_path / "run").rows
    first = {r["status"] for r in rows if r["iteration"] == 1}
    assert len(first) == 1, first
    status = first.pop()
    assert status.startswith("error: agent 2 at sample 100: Ros2PlantError: no sensor_msgs/JointState on "
                             "/arm2/joint_states within 0.5 s after the torque of sample 100 was sent on "
                             "/arm2/effort_controller/commands"), status
    assert {r["samples"] for r in rows if r["iteration"] == 1} == {100}
    assert {r["status"] for r in rows if r["iteration"] > 1} == {"complete"}
    # one trial in three ended as an error: the run says so first, and its exit status
    assert rc == 3 and "1 of 3 trials (33 %) ended as errors of an agent's code or robot" in log, log


@pytest.mark.parametrize("flag, words", [
    (["--names", "wrong"], "has no joint ['joint1', 'joint2'] of the arm (it has ['other_1', 'other_0', "
                           "'gripper_finger_joint']): publish the arm's joints ['joint1', 'joint2'], or set "
                           "arm.joints"),
    (["--short"], "has 3 names, 3 positions and 2 velocities"),
], ids=["joint-names", "lengths"])
def test_a_joint_state_the_arm_cannot_read_ends_each_trial_naming_the_fix(ros_domain, procs, tmp_path, flag, words):
    path = _team(tmp_path, timeout=0.5)
    _robots(procs, path, *flag, agents=(1,))
    _robots(procs, path, agents=(2,))
    rc, log = _dilic_simulate(procs, path, tmp_path / "run", timeout=120)
    rows = results.read(tmp_path / "run").rows
    assert len({r["iteration"] for r in rows}) == 3  # every trial ran, none hung
    for r in rows:
        assert r["status"].startswith("error: agent 1 at sample 0: Ros2PlantError: the JointState on "
                                      "/arm1/joint_states "), r["status"]
        assert words in r["status"], r["status"]
    assert rc == 3, log


def test_no_robot_at_all_ends_each_trial_at_its_start_naming_the_topic(ros_domain, procs, tmp_path):
    # agent 1's robot has all the time discovery takes on a loaded machine; agent 2 has none
    path = _team(tmp_path, timeout=0.5, agent2="start_timeout = 1.0\n")
    _robots(procs, path, agents=(1,))
    rc, log = _dilic_simulate(procs, path, tmp_path / "run", timeout=120)
    rows = results.read(tmp_path / "run").rows
    assert len({r["iteration"] for r in rows}) == 3
    assert {r["status"] for r in rows} == {
        "error: agent 2 at sample 0: Ros2PlantError: no sensor_msgs/JointState on /arm2/joint_states within 1 s "
        "after the start state was asked on /arm2/dilic/start: is the robot (its joint_state_broadcaster and "
        "effort controller) running, in this ROS_DOMAIN_ID, under namespace '/arm2'? (arm.ros2: namespace, "
        "state, command, timeout)"}
    assert rc == 3, log


def test_without_the_ros2_extra_the_plant_says_how_to_install_it(tmp_path):
    path = _team(tmp_path)
    code = ("import sys; sys.modules['rclpy'] = None\n"
            "from dilic.cli.main import app\n"
            f"sys.argv = ['dilic', 'simulate', {str(path)!r}, '--out', {str(tmp_path / 'run')!r}, '--no-plots']\n"
            "app()\n")
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    out = p.stdout + p.stderr
    assert p.returncode != 0, out
    assert "arm.plant = \"ros2\" needs ROS 2's Python client on the agent's host: pip install 'dilic[ros2]'" in out
    assert "Traceback" not in out, out
