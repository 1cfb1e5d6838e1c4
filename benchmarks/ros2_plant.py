"""A robot behind ROS 2 as the plant (arm.plant = "ros2"): the time of a sample, in one run.

    .venv/bin/python benchmarks/ros2_plant.py [--samples 2000] [--iterations 2] [--agents 2]

Starts one lock-step robot node per agent (tests/ros2_robot.py: rclpy, dilic's built-in
plant stepped once per command, each in a process of its own), runs the paper's team on
them with `dilic simulate` (trials of --samples samples at dt = 1 ms), and the same team
on the built-in plant (services engine) in the same run. Prints, per run, the wall time
of a trial's sample (per agent-step: the team steps its agents one after another in one
process) and the ratio. The round trip of a command and its state is what a robot behind
ROS 2 must fit in dt at its control rate. Recorded in docs/benchmarks.md.
"""

from __future__ import annotations

import argparse
import os
import random
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
ROBOT = ROOT / "tests" / "ros2_robot.py"


def team(path: Path, samples: int, iterations: int, agents: int, plant: str) -> None:
    lines = [f'name = "bench"\nT = {samples / 1000}\niterations = {iterations}\n'
             f'trial_length = {{ kind = "fixed" }}\nedges = {[[i, i + 1] for i in range(1, agents)]}\nleaders = [1]\n',
             f'[arm]\nplant = "{plant}"\n']
    if plant == "ros2":
        lines.append("[arm.ros2]\ntimeout = 5.0\n")
    for i in range(1, agents + 1):
        lines.append(f"[[agents]]\nid = {i}\noffset = [{0.1 * i}, {0.1 * i}]\n")
        if plant == "ros2":
            lines.append(f'[agents.arm.ros2]\nnamespace = "/arm{i}"\n')
    path.write_text("\n".join(lines))


def simulate(path: Path, out: Path) -> float:
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-m", "dilic.cli.main", "simulate", str(path), "--out", str(out), "--no-plots",
                    "--keep-trials", "0", "--engine", "services"], check=True, capture_output=True)
    return time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=2000)
    ap.add_argument("--iterations", type=int, default=2)
    ap.add_argument("--agents", type=int, default=2)
    args = ap.parse_args()
    os.environ.setdefault("ROS_DOMAIN_ID", str(random.randint(101, 200)))
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    steps = args.samples * args.iterations * args.agents
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        team(tmp / "ros2.toml", args.samples, args.iterations, args.agents, "ros2")
        team(tmp / "model.toml", args.samples, args.iterations, args.agents, "model")
        robots = [subprocess.Popen([sys.executable, str(ROBOT), str(tmp / "ros2.toml"), str(i)],
                                   stdout=subprocess.PIPE, text=True) for i in range(1, args.agents + 1)]
        try:
            for r in robots:
                assert r.stdout.readline().strip() == "ready"
            # the start-up (Python, the slices, discovery) is in both: a run of one sample a trial measures it
            team(tmp / "ros2-1.toml", 1, 1, args.agents, "ros2")
            team(tmp / "model-1.toml", 1, 1, args.agents, "model")
            for a, b in (("ros2-1.toml", "ros2.toml"), ("model-1.toml", "model.toml")):
                (tmp / a).write_text((tmp / a).read_text().replace('name = "bench"', 'name = "bench1"'))
            base_ros2 = simulate(tmp / "ros2-1.toml", tmp / "r1")
            ros2 = simulate(tmp / "ros2.toml", tmp / "r")
            base_model = simulate(tmp / "model-1.toml", tmp / "m1")
            model = simulate(tmp / "model.toml", tmp / "m")
        finally:
            for r in robots:
                r.terminate()
                r.wait(timeout=10)
    ros2_us = 1e6 * (ros2 - base_ros2) / steps
    model_us = 1e6 * (model - base_model) / steps
    print(f"{args.agents} agents, {args.iterations} trials of {args.samples} samples, dt = 1 ms, in one process")
    print(f"  built-in plant (services engine): {model_us:8.1f} us per agent-step")
    print(f"  robot node over ROS 2 (lock-step): {ros2_us:8.1f} us per agent-step ({ros2_us / model_us:.1f}x)")
    print(f"  start-up of a run: {base_ros2:.2f} s with ROS 2, {base_model:.2f} s without")


if __name__ == "__main__":
    main()
