"""The learning study of docs/learning.md: runs named variants of the paper's
experiment and writes their metrics to docs/learning/data/<variant>.csv.

    .venv/bin/python docs/learning/study.py VARIANT [VARIANT ...]    # or: all
    .venv/bin/python docs/learning/study.py --plot                   # figures from the data

Each variant is a list of --set overrides on the paper's experiment with the
law that was dilic's default when this study was made (P from 10 to 30 over
iterations 1-21, Q-filter at 10 Hz; without the stabilisers added since, which
PREVIOUS turns off). The data files in data/ were written by the commands of
docs/learning.md's appendix.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

from dilic.agents import config
from dilic.agents.results import metrics_csv
from dilic.agents.services.simulate import simulate

HERE = Path(__file__).parent
DATA = HERE / "data"

CONST10 = ["gains.P=10", "gains.P_final=10"]  # the paper's constant P = 10
VARIANTS: dict[str, list[str]] = {
    "exact": ["iterations=200", "q_filter.f_q=0", *CONST10],
    "P5": ["iterations=100", "gains.P=5", "gains.P_final=5"],
    "P10": ["iterations=300", *CONST10],
    "P15": ["iterations=300", "gains.P=15", "gains.P_final=15"],
    "P20": ["iterations=300", "gains.P=20", "gains.P_final=20"],
    "ramp10-20-20": ["iterations=300", "gains.P=10", "gains.P_final=20", "gains.P_ramp=20"],
    "ramp10-20-40": ["iterations=300", "gains.P=10", "gains.P_final=20", "gains.P_ramp=40"],
    "ramp10-30-20": ["iterations=300", "gains.P=10", "gains.P_final=30", "gains.P_ramp=20"],  # the default
    "ramp10-30-30": ["iterations=300", "gains.P=10", "gains.P_final=30", "gains.P_ramp=30"],
    "ramp10-30-40": ["iterations=300", "gains.P=10", "gains.P_final=30", "gains.P_ramp=40"],
    "ramp10-40-40": ["iterations=300", "gains.P=10", "gains.P_final=40", "gains.P_ramp=40"],
    "ramp10-30-20-seed1": ["iterations=300", "seed=1"],
    "ramp10-30-20-seed2": ["iterations=300", "seed=2"],
    "ramp10-30-20-seed3": ["iterations=300", "seed=3"],
    "ramp10-30-20-fixed": ["iterations=300", 'trial_length={kind="fixed"}'],
    "eta_r5": ["iterations=100", "gains.eta_r=5", *CONST10],
    "eta_r20": ["iterations=100", "gains.eta_r=20", *CONST10],
    "fq5": ["iterations=100", "q_filter.f_q=5", *CONST10],
    "fq20": ["iterations=100", "q_filter.f_q=20", *CONST10],
}


# the previous default: today's default without delta normalised, gains tied to dt, the loop-gain bound, revert and backoff
PREVIOUS = ["gains.normalise=false", "gains.dt_ref=0", "gains.loop_gain=0", "gains.revert=false", "gains.backoff=1",
            "gains.estimate=false", "gains.hold_start=false", "gains.eta_theta=0.1", "gains.eta_sigma=0.1",
            "gains.P_final=30"]


def run(name: str) -> None:
    exp = config.load(None, PREVIOUS + VARIANTS[name])
    t0 = time.perf_counter()
    rows = simulate(experiment=exp)
    DATA.mkdir(exist_ok=True)
    (DATA / f"{name}.csv").write_text(metrics_csv(rows))
    print(f"{name}: {exp.iterations} iterations in {time.perf_counter() - t0:.0f} s", flush=True)


if __name__ == "__main__" and sys.argv[1:] != ["--plot"]:
    names = sys.argv[1:]
    if names == ["all"]:
        names = list(VARIANTS)
    for n in names:
        run(n)


def plot() -> None:
    """The study's figures, from the data files."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from criteria import load  # noqa: E402 (this folder)

    def series(name: str, agent: int, col: str):
        rs = load(name)[agent]
        ks = sorted(rs)
        return ks, [float(rs[k][col]) for k in ks]

    groups = {
        "exact_vs_default": (["exact", "P10", "ramp10-30-20"], "the exact law, P = 10, and the default (P 10 -> 30 over 20 iterations)"),
        "gain_P": (["P5", "P10", "P15", "P20", "ramp10-20-20", "ramp10-30-20", "ramp10-40-40"], "feedback gain P"),
        "rate_eta_r": (["eta_r5", "P10", "eta_r20"], "rate eta_r (5, 10, 20; P = 10)"),
        "q_filter": (["fq5", "P10", "fq20"], "Q-filter cut-off f_q (5, 10, 20 Hz; P = 10)"),
        "seeds": (["ramp10-30-20", "ramp10-30-20-seed1", "ramp10-30-20-seed2", "ramp10-30-20-seed3",
                   "ramp10-30-20-fixed"], "the default over trial-length seeds 0-3 and fixed full-length trials"),
    }
    for fig_name, (names, title) in groups.items():
        fig, axes = plt.subplots(1, 2, figsize=(11, 4), sharey=True)
        for ax, col in zip(axes, ("gamma_rms", "gamma_max")):
            for n in names:
                if not (DATA / f"{n}.csv").exists():
                    continue
                k, v = series(n, 2, col)
                ax.semilogy(k, [x / v[0] for x in v], lw=1, label=n)
            ax.set(xlabel="iteration k", ylabel=f"{col} / its value at k = 1 (agent 2)")
            ax.grid(True, which="both", alpha=0.3)
        axes[0].set_ylim(1e-4, 10)
        axes[1].legend(fontsize=8)
        fig.suptitle(title)
        fig.tight_layout()
        fig.savefig(HERE / f"{fig_name}.png", dpi=100)
        plt.close(fig)


if __name__ == "__main__" and sys.argv[1:] == ["--plot"]:
    plot()
