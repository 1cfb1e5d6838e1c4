"""A team of URDF arms with each agent's disturbance offset set to the gravity of its
own arm at its start pose, G(q_i(0)): the model plant then sees the torque of a
gravity compensation at the start pose, outside the law (a screen of docs/learning.md,
"Five levers for the SO teams that did not work").

    .venv/bin/python docs/learning/arms/gravity_offset.py IN.toml OUT.toml
"""

from __future__ import annotations

import argparse
import tomllib
from pathlib import Path

import numpy as np

from dilic.agents.config import model_files
from dilic.agents.config.tomlout import dumps
from dilic.agents.core.arms import UrdfModel


def start_of_reference(joints: list[dict]) -> np.ndarray:
    """q_0(0) of a reference of sinusoids: each joint's offset plus its cos terms' amplitudes."""
    return np.array([j.get("offset", 0.0) + sum(t["amplitude"] for t in j["terms"] if t["fn"] == "cos")
                     for j in joints])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("team", type=Path)
    ap.add_argument("out", type=Path)
    args = ap.parse_args()
    cfg = tomllib.loads(args.team.read_text())
    q0 = start_of_reference(cfg["reference"]["joints"])
    for a in cfg["agents"]:
        arm = a.get("arm", cfg["arm"])
        text = model_files.read(model_files.resolve(arm["urdf"], args.team.parent), "urdf")
        model = UrdfModel(text, tuple(arm["joints"]) if arm.get("joints") else None, base=arm.get("base"),
                          tip=arm.get("tip"))
        G = model.gravity(list(q0 + np.array(a["offset"])))
        for joint, g in zip(a["disturbance"]["joints"], G):
            joint["offset"] = round(float(g), 6)
        print(f"agent {a['id']}: G(q(0)) = {np.round(G, 4).tolist()} N m")
    args.out.write_text(dumps(cfg))


if __name__ == "__main__":
    main()
