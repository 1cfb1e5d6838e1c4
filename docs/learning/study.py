"""The learning study of docs/learning.md: runs named variants of the paper's
experiment and writes their metrics to docs/learning/data/<variant>.csv.

    .venv/bin/python docs/learning/study.py VARIANT [VARIANT ...]    # or: all
    .venv/bin/python docs/learning/study.py --plot                   # figures from the data

Each variant is a list of --set overrides on the paper's experiment.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

from dilic.agents import config
from dilic.agents.results import metrics_csv
from dilic.agents.simulate import simulate

HERE = Path(__file__).parent
DATA = HERE / "data"

VARIANTS: dict[str, list[str]] = {
    "exact": ["q_filter.f_q=0", "iterations=200"],
    "P10": ["iterations=300", "gains.P=10"],
    "P20": ["iterations=300", "gains.P=20"],
    "P15": ["iterations=300", "gains.P=15"],
    "ramp10-20-20": ["iterations=300", "gains.P=10", "gains.P_final=20", "gains.P_ramp=20"],
    "ramp10-20-40": ["iterations=300", "gains.P=10", "gains.P_final=20", "gains.P_ramp=40"],
    "ramp10-30-40": ["iterations=300", "gains.P=10", "gains.P_final=30", "gains.P_ramp=40"],
    "ramp10-30-30": ["iterations=300", "gains.P=10", "gains.P_final=30", "gains.P_ramp=30"],
    "ramp10-40-40": ["iterations=300", "gains.P=10", "gains.P_final=40", "gains.P_ramp=40"],
    "ramp10-30-20": ["iterations=300", "gains.P=10", "gains.P_final=30", "gains.P_ramp=20"],
    "ramp10-30-20-seed1": ["iterations=300", "gains.P=10", "gains.P_final=30", "gains.P_ramp=20", "seed=1"],
    "ramp10-30-20-seed2": ["iterations=300", "gains.P=10", "gains.P_final=30", "gains.P_ramp=20", "seed=2"],
    "ramp10-30-20-seed3": ["iterations=300", "gains.P=10", "gains.P_final=30", "gains.P_ramp=20", "seed=3"],
    "ramp10-30-20-fixed": ["iterations=300", "gains.P=10", "gains.P_final=30", "gains.P_ramp=20",
                           'trial_length={kind="fixed"}'],
    "eta_r5": ["iterations=100", "gains.eta_r=5"],
    "eta_r20": ["iterations=100", "gains.eta_r=20"],
    "fq5": ["iterations=100", "q_filter.f_q=5"],
    "fq20": ["iterations=100", "q_filter.f_q=20"],
    "P5": ["iterations=100", "gains.P=5"],
}


def run(name: str) -> None:
    exp = config.load(None, VARIANTS[name])
    t0 = time.perf_counter()
    rows = simulate(experiment=exp)
    DATA.mkdir(exist_ok=True)
    (DATA / f"{name}.csv").write_text(metrics_csv(rows))
    print(f"{name}: {exp.iterations} iterations in {time.perf_counter() - t0:.0f} s", flush=True)


if __name__ == "__main__":
    names = sys.argv[1:]
    if names == ["all"]:
        names = list(VARIANTS)
    for n in names:
        run(n)
