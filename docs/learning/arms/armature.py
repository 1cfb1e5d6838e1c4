"""The TIAGo teams of the real-arm suite with an armature on every TIAGo joint
(docs/learning.md, Real arms): writes one TOML file per team and value, the
suite's teams otherwise unchanged, for `dilic sweep`.

    .venv/bin/python docs/learning/arms/armature.py --out runs/tiago-armature/teams
    .venv/bin/dilic sweep runs/tiago-armature/teams --set dt=0.001,0.002 -j 2 --out runs/tiago-armature/sweep
    .venv/bin/python docs/learning/arms/table.py runs/tiago-armature/sweep
"""

from __future__ import annotations

import argparse
import tomllib
from pathlib import Path

from dilic.agents.config.tomlout import dumps

HERE = Path(__file__).parent
TEAMS = ("08", "09", "11", "12", "15")  # the teams with a TIAGo arm
VALUES = (1e-4, 1e-3, 1e-2)  # [kg m^2] on every joint of each TIAGo arm


def with_armature(src: Path, value: float, arm: str = "tiago") -> dict:
    """The team of ``src`` with ``armature = value`` on every arm whose URDF names ``arm``;
    relative URDF paths made absolute, so that the file loads from anywhere."""
    data = tomllib.loads(src.read_text())
    for table in [data["arm"], *(a["arm"] for a in data["agents"] if "arm" in a)]:
        if arm in table.get("urdf", ""):
            table["armature"] = value
        if "urdf" in table and not table["urdf"].startswith("example-robot-data:"):
            table["urdf"] = str((src.parent / table["urdf"]).resolve())
    return data


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, required=True)
    args = ap.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    for team in TEAMS:
        (src,) = HERE.glob(f"{team}-*.toml")
        for v in VALUES:
            (args.out / f"{src.stem}-arm{v:g}.toml").write_text(dumps(with_armature(src, v)))
    print(f"{len(TEAMS) * len(VALUES)} teams in {args.out}")


if __name__ == "__main__":
    main()
