"""The real-arm suite of docs/learning.md: teams of stock URDF arms drawn from one
seed, one TOML file each.

    .venv/bin/python docs/learning/arms/generate.py [--seed 2027] [--out docs/learning/arms]

Every serial arm of example-robot-data that loads (UR3, UR5, UR10, Kinova Gen2,
Unitree Z1, Franka Panda, UFactory xArm7, a TIAGo's and a Talos's arm cut out by
base and tip, SO-100, SO-101) and the 3-link example, in groups of one joint count.
Teams of 2-8 agents (2-6 for 7-joint arms), the graph kinds of the two-link suite,
homogeneous or mixed within a group, one to three leaders. Each agent's formation
offset is its own arm's home pose: drawn uniformly in the middle half of each
joint's range (within +-1.2 rad of 0), then moved away from the limits so that
offset, reference and impedance deviation stay 0.2 rad inside them. The
reference moves every joint by 0.05-0.2 rad at 0.1-0.4 Hz; the measured
interaction torque tau_e of each agent is scaled to the impedance (its
deviation tau_e / K_d is 0.02-0.08 rad); the unknown disturbance d to the arm
(2-5 % of its gravity torque at home, at least 0.01 N m, at 1-3 Hz). URDF Coulomb
friction is ignored (arm.friction = "ignore"); joint damping acts. The sample
time is not in the files: the sweep sets it (dt = 1 ms and 2 ms). The teams were
drawn, not chosen: the same seed gives the same files, and no team was edited.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import numpy as np

from dilic.agents import config
from dilic.agents.config import model_files
from dilic.agents.config.tomlout import dumps
from dilic.agents.core import arms

R = model_files.ROBOTS_PREFIX
# name: (urdf, joints, base, tip)
ARMS = {
    "ur3": (R + "ur_description/urdf/ur3_robot.urdf", None, None, None),
    "ur5": (R + "ur_description/urdf/ur5_robot.urdf", None, None, None),
    "ur10": (R + "ur_description/urdf/ur10_robot.urdf", None, None, None),
    "kinova": (R + "kinova_description/robots/kinova.urdf", None, None, None),
    "z1": (R + "z1_description/urdf/z1.urdf", [f"joint{i}" for i in range(1, 7)], None, None),
    "panda": (R + "panda_description/urdf/panda.urdf", [f"panda_joint{i}" for i in range(1, 8)], None, None),
    "xarm7": (R + "xarm_description/urdf/xarm7.urdf", None, None, None),
    "tiago": (R + "tiago_description/robots/tiago_no_hand.urdf", None, "torso_lift_link", "arm_7_link"),
    "talos": (R + "talos_data/robots/talos_reduced.urdf", None, "torso_2_link", "arm_left_7_link"),
    "so100": (R + "so_arm_description/urdf/so100.urdf",
              ["shoulder_pan", "shoulder_lift", "elbow_flex", "wrist_flex", "wrist_roll"], None, None),
    "so101": (R + "so_arm_description/urdf/so101.urdf",
              ["shoulder_pan", "shoulder_lift", "elbow_flex", "wrist_flex", "wrist_roll"], None, None),
    "three": ("../../../examples/arms/three_link.urdf", None, None, None),  # relative to the TOML files
}
GROUPS = {
    "six": ["ur3", "ur5", "ur10", "kinova", "z1"],
    "seven": ["panda", "xarm7", "tiago", "talos"],
    "five": ["so100", "so101"],
    "three": ["three"],
}
SIZES = {"six": (2, 8), "seven": (2, 6), "five": (2, 8), "three": (2, 8)}
KINDS = ("line", "ring", "star", "tree", "complete", "random")
TEAMS = {"six": 8, "seven": 8, "five": 4, "three": 4}
K_D = 6.0  # the impedance's stiffness (the default's K_d at large k)


def _two_link_suite():
    """docs/learning/teams/generate.py, the two-link suite's generator: its graph kinds."""
    import importlib.util

    spec = importlib.util.spec_from_file_location("two_link_suite", Path(__file__).parent.parent / "teams" / "generate.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


edges_of = _two_link_suite().edges_of


def arm_table(name: str) -> dict:
    urdf, joints, base, tip = ARMS[name]
    t = {"model": "urdf", "urdf": urdf}
    for key, v in (("joints", joints), ("base", base), ("tip", tip)):
        if v is not None:
            t[key] = v
    text = model_files.read(model_files.resolve(urdf, Path(__file__).parent), "urdf")
    model = arms.UrdfModel(text, tuple(joints) if joints else None, base=base, tip=tip)
    if any(f > 0 for f in model.model.friction):
        t["friction"] = "ignore"
    return t, model


def signal(amps: list[float], freqs: list[float], fns: list[str], offset: list[float] | None = None) -> dict:
    return {"joints": [{"offset": float(offset[j]) if offset else 0.0,
                        "terms": [{"amplitude": float(a), "freq_hz": float(f), "fn": fn}]}
                       for j, (a, f, fn) in enumerate(zip(amps, freqs, fns))]}


def team(group: str, index: int, rng: np.random.Generator) -> dict:
    import pinocchio as pin

    lo, hi = SIZES[group]
    N = int(rng.integers(lo, hi + 1))
    kind = KINDS[(index - 1) % len(KINDS)] if index <= len(KINDS) else KINDS[int(rng.integers(len(KINDS)))]
    edges = edges_of(kind, N, rng)
    leaders = sorted(int(x) for x in rng.choice(np.arange(1, N + 1), size=int(rng.integers(1, min(3, N) + 1)),
                                                 replace=False))
    members = GROUPS[group]
    same = len(members) == 1 or rng.random() < 0.4
    names = [members[int(rng.integers(len(members)))]] * N if same else [members[int(rng.integers(len(members)))]
                                                                           for _ in range(N)]
    n = arm_table(names[0])[1].n
    amp = np.round(rng.uniform(0.05, 0.2, n), 3)
    freq = np.round(rng.uniform(0.1, 0.4, n), 3)
    fns = [["sin", "cos"][int(rng.integers(2))] for _ in range(n)]
    agents = []
    for i, name in enumerate(names, start=1):
        table, model = arm_table(name)
        qlo, qhi, _ = model.limits()
        qlo, qhi = np.maximum(qlo, -math.pi), np.minimum(qhi, math.pi)
        dev = rng.uniform(0.02, 0.08, n)  # the impedance's deviation tau_e / K_d [rad]
        margin = amp + dev + 0.2
        mid, half = (qlo + qhi) / 2, (qhi - qlo) / 4
        home = np.clip(rng.uniform(mid - half, mid + half), -1.2, 1.2)
        home = np.clip(home, qlo + margin, qhi - margin)
        data = model.model.createData()
        grav = np.abs(pin.rnea(model.model, data, home, np.zeros(n), np.zeros(n)))
        d_amp = np.maximum(0.01, rng.uniform(0.02, 0.05, n) * grav)
        agents.append({
            "id": i, "offset": [float(x) for x in np.round(home, 3)], "arm": table,
            "interaction_force": signal(np.round(K_D * dev, 3), np.round(rng.uniform(0.1, 0.4, n), 3),
                                        ["sin"] * n),
            "disturbance": signal(np.round(d_amp, 4), np.round(rng.uniform(1.0, 3.0, n), 3), ["sin"] * n),
        })
    trial = {"kind": "mixture", "T_min": 4.0} if rng.random() < 0.5 else {"kind": "uniform", "low": 4.0,
                                                                          "high": 8.0}
    label = names[0] if same else "mixed"
    imp = {"M_d": {"value": [1.0] * n, "per_k": [0.0] * n}, "C_d": {"value": [15.4] * n, "per_k": [0.1] * n},
           "K_d": {"value": [K_D] * n, "per_k": [1.5] * n}}
    return {"name": f"{group}{index}-{label}-{kind}-N{N}", "arm": dict(agents[0]["arm"]), "agents": agents,
            "edges": [[a, b, float(np.round(rng.uniform(0.5, 1.5), 3))] for a, b in edges],
            "leaders": leaders, "reference": signal(amp, freq, fns), "interaction_force": agents[0]["interaction_force"],
            "disturbance": agents[0]["disturbance"], "impedance": imp, "T": 8.0, "trial_length": trial,
            "iterations": 100}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=2027)
    ap.add_argument("--out", type=Path, default=Path(__file__).parent)
    args = ap.parse_args()
    rng = np.random.default_rng(args.seed)
    args.out.mkdir(parents=True, exist_ok=True)
    n = 0
    for group, count in TEAMS.items():
        for k in range(1, count + 1):
            data = team(group, k, rng)
            path = args.out / f"{n:02d}-{data['name']}.toml"
            path.write_text(f"# team {n} of the real-arm suite (docs/learning/arms/generate.py --seed {args.seed})\n"
                            + dumps(data))
            try:
                exp = config.load(path)  # refuses a bad team
            except Exception:
                path.unlink()
                raise
            print(path, f"N = {len(exp.agents)}, n = {exp.n}, leaders {exp.leaders}, {len(exp.edges)} edges")
            n += 1


if __name__ == "__main__":
    main()
