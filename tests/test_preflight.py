"""`dilic config check` dry-runs trial 1 on the arms' models: a first trial that would
end on a safety stop is named before anything moves, with what drives the joint."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

from dilic.agents import config
from dilic.agents.config import model_files
from dilic.agents.services import preflight


def run_cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "dilic.cli.main", *args], capture_output=True, text=True,
                          timeout=120, env={**os.environ, "COLUMNS": "400"})

pytest.importorskip("pinocchio")

TIAGO = f'"{model_files.ROBOTS_PREFIX}tiago_description/robots/tiago_no_hand.urdf"'


def tiago_pair(tmp_path, armature: str = "") -> str:
    """Two TIAGo arms, a leader and a follower, with the real-arm suite's kind of
    disturbance: 0.01 N m at 1.9 Hz on every joint, the wrist's link 4e-6 kg m^2."""
    d = ", ".join(['{ offset = 0.0, terms = [{ amplitude = 0.01, freq_hz = 1.9, fn = "sin" }] }'] * 7)
    z = ", ".join(["{ offset = 0.0, terms = [] }"] * 7)
    ref = ", ".join(['{ offset = 0.0, terms = [{ amplitude = 0.1, freq_hz = 0.2, fn = "sin" }] }'] * 7)
    seven = lambda v: "[" + ", ".join([v] * 7) + "]"  # noqa: E731
    text = f"""
name = "tiago-pair"
edges = [[1, 2]]
leaders = [1]
T = 2.0
iterations = 3
trial_length = {{ kind = "fixed" }}
[arm]
model = "urdf"
urdf = {TIAGO}
base = "torso_lift_link"
tip = "arm_7_link"
friction = "ignore"
{armature}
[[agents]]
id = 1
offset = [1.2, -0.581, 0.351, 1.119, -0.174, 0.234, 0.422]
[[agents]]
id = 2
offset = [1.2, 0.205, -1.2, 1.2, -0.42, -0.313, -0.086]
[reference]
joints = [{ref}]
[interaction_force]
joints = [{z}]
[disturbance]
joints = [{d}]
[impedance.M_d]
value = {seven("1.0")}
per_k = {seven("0.0")}
[impedance.C_d]
value = {seven("15.4")}
per_k = {seven("0.1")}
[impedance.K_d]
value = {seven("6.0")}
per_k = {seven("1.5")}
"""
    path = tmp_path / f"tiago{'-armature' if armature else ''}.toml"
    path.write_text(text)
    return str(path)


def test_a_first_trial_that_would_leave_the_limits_is_named_with_its_cause(tmp_path):
    first = preflight.first_trial(config.load(tiago_pair(tmp_path)))
    assert first.failed and first.samples < 50 and first.of == 2000, first
    assert first.status.startswith("safety stop: agent ") and "|q7'|" in first.status, first.status
    for words in ("joint 7 (arm_7_joint)", "inertia at the start pose is 4.01e-06 kg m^2",
                  "up to 0.01 N m on it", "rad/s^2", "speed limit of 1.76 rad/s", "P = 10 /s", "arm.armature"):
        assert words in first.why, first.why


def test_the_check_exits_3_on_it_and_an_armature_lets_the_first_trial_run(tmp_path):
    bad = run_cli("config", "check", tiago_pair(tmp_path))
    assert bad.returncode == 3, bad.stdout + bad.stderr
    assert "warning: trial 1, dry-run on the arms' models, ends at sample" in bad.stderr.replace("\n", " ")
    # a reflected motor inertia of 1e-3 kg m^2 per joint (a URDF holds none)
    good = run_cli("config", "check", tiago_pair(tmp_path, "armature = 0.001"))
    assert good.returncode == 0, good.stdout + good.stderr
    assert "trial 1, dry-run on the arms' models: 2000 of 2000 samples, complete" in good.stdout
    skipped = run_cli("config", "check", "--no-dry-run", tiago_pair(tmp_path))
    assert skipped.returncode == 0 and "dry-run" not in skipped.stdout, skipped.stdout


def test_the_paper_s_first_trial_runs_whole():
    first = preflight.first_trial(config.load(None))
    assert not first.failed and first.status == "complete" and first.samples == first.of == 12000
    assert first.why == ""


def test_config_check_says_where_a_deep_graph_caps_the_loop_gain():
    """A graph deeper than gains.depth_ref hops runs with a loop_gain of depth_rate dt for
    every agent, not the loop_gain its config.toml prints: the check says so, with the
    value in force; a graph of at most depth_ref hops is not mentioned."""
    from pathlib import Path

    docs = Path(__file__).parent.parent / "docs" / "learning"
    deep = run_cli("config", "check", "--no-dry-run", "--dt", "0.002", str(docs / "deep" / "chain-line-N10.toml"))
    assert deep.returncode == 0, deep.stderr
    assert ("graph: 9 hops from a leader, more than gains.depth_ref = 6: every agent's loop_gain is 0.04 "
            "(depth_rate 20 /s), not 0.11") in deep.stdout
    off = run_cli("config", "check", "--no-dry-run", "--set", "gains.depth_ref=0", str(docs / "deep" / "chain-line-N10.toml"))
    six = run_cli("config", "check", "--no-dry-run", str(docs / "teams" / "01-line1-N7.toml"))
    ur5 = run_cli("config", "check", "--no-dry-run", str(docs / "deep" / "ur5-line-N12.toml"))  # D = M: no cap
    assert off.returncode == six.returncode == ur5.returncode == 0
    assert "depth_ref" not in off.stdout + six.stdout + ur5.stdout
    # gains.hold_hops is another setting: it holds the far followers of both lines, none of the six's
    assert "agents 8, 9, 10, 11, 12 are more than gains.hold_hops = 6" in ur5.stdout
    assert "hops" not in six.stdout


def test_config_check_says_which_light_arms_loop_arm_lowers_the_loop_gain_of():
    """gains.loop_arm lowers the loop_gain of a two-link agent whose fastest loop through
    its arm would pass loop_arm per sample: config.toml prints the team's 0.11, so the
    check names the agents and the values in force; with the bound off, a URDF team (its
    D is from the inertia) and a deep graph whose depth cap is lower already, it says
    nothing of it."""
    from pathlib import Path

    docs = Path(__file__).parent.parent / "docs" / "learning"
    star = docs / "teams-wide" / "02-wide-star3-N7.toml"
    light = run_cli("config", "check", "--no-dry-run", str(star))
    assert light.returncode == 0, light.stderr
    assert ("arms: gains.loop_arm = 2 lowers the loop_gain of agent 3 to 0.0701, agent 4 to 0.0675 (not 0.11), "
            "and its loop_total in the same ratio") in light.stdout
    off = run_cli("config", "check", "--no-dry-run", "--set", "gains.loop_arm=0", str(star))
    panda = run_cli("config", "check", "--no-dry-run", str(Path(__file__).parent.parent / "examples" / "panda.toml"))
    chain = run_cli("config", "check", "--no-dry-run", str(docs / "deep" / "chain-line-N10.toml"))
    assert off.returncode == panda.returncode == chain.returncode == 0
    assert "loop_arm" not in off.stdout + panda.stdout + chain.stdout
