"""The paper's figures from a results folder, as PNG and PDF under ``plots/``.

    error_per_iteration   mean |gamma_i| per iteration, every agent (paper fig. 3)
    gamma_agent<I>        |gamma_i(t)| at iterations 1, 3, 5, 10 and the last (figs. 4-5)
    torque_agent<I>       |tau_i(t)| at the last iteration (figs. 6-7)
    trial_lengths         T_k per iteration (fig. 8)

Trials that ended early are marked, by cause, on the per-iteration figures; the
time-series figures use the trials whose files were kept (``--keep-trials``).
"""

from __future__ import annotations

import io
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from ..core import ends  # noqa: E402
from .folder import Results, early_ends, read  # noqa: E402
from .storage import atomic_write_bytes  # noqa: E402

# how an early end is drawn, by cause
EARLY_STYLE = {ends.SAFETY: ("x", "tab:red"), ends.DIVERGED: ("X", "darkred"), ends.STOPPED: ("|", "tab:gray"),
               ends.LOST: ("v", "tab:purple"), ends.TIMEOUT: ("1", "tab:brown"), ends.ERROR: ("*", "k")}

SNAPSHOTS = (1, 3, 5, 10)


def _save(fig: plt.Figure, out: Path, name: str) -> list[Path]:
    paths = []
    for ext in ("png", "pdf"):
        buf = io.BytesIO()
        # fixed metadata: the same run gives the same PDF bytes
        meta = {"CreationDate": None} if ext == "pdf" else {"Software": None}
        fig.savefig(buf, format=ext, dpi=120, metadata=meta)
        path = out / f"{name}.{ext}"
        atomic_write_bytes(path, buf.getvalue())
        paths.append(path)
    plt.close(fig)
    return paths


def render(results: Results | str | Path) -> list[Path]:
    """Draw every figure of a results folder (its path, or what :func:`dilic.agents.results.read`
    gave) into its ``plots/``; returns the files written."""
    if not isinstance(results, Results):
        results = read(results)
    out = results.out / "plots"
    out.mkdir(exist_ok=True)
    written: list[Path] = []
    its = results.iterations
    if not its:
        return written
    last = its[-1]

    early = early_ends(results.rows).statuses
    fig, ax = plt.subplots(figsize=(6.4, 4.0), layout="constrained")
    for i in results.agents:
        k, v = results.series(i, "gamma_rms")
        ax.semilogy(k, v, marker="o", ms=3, label=f"agent {i}")
    _mark_early(ax, results, early, "gamma_rms")
    # rms, as the summary table and metrics.csv's gamma_rms (the paper's fig. 3 shows the mean)
    ax.set(xlabel="iteration k", ylabel="rms |gamma_i| over the trial [rad/s]", title="Impedance error per trial")
    ax.xaxis.get_major_locator().set_params(integer=True)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    written += _save(fig, out, "error_per_iteration")

    kept = [k for k in its if results.has_trial(k)]
    last = kept[-1] if kept else last
    snapshots = [k for k in SNAPSHOTS if k in kept and k != last] + ([last] if kept else [])
    trials = {k: results.trial(k) for k in snapshots}
    for i in results.agents if kept else []:
        fig, ax = plt.subplots(figsize=(6.4, 4.0), layout="constrained")
        seen = []
        for k in snapshots:
            g = trials[k][f"agent{i}/gamma"]
            # a log axis: the later trials' errors are orders of magnitude below the first's
            norm = np.linalg.norm(g, axis=1)
            ax.semilogy(trials[k]["t"][: len(g)], norm, lw=1, label=f"k = {k}")
            seen.append(norm[1:][norm[1:] > 0])
        seen = np.concatenate(seen) if seen else np.zeros(0)
        if seen.size:  # gamma(0) = 0 and the first samples' near-zero errors would stretch the axis to 1e-15
            ax.set_ylim(bottom=float(np.percentile(seen, 0.5)))
        ax.set(xlabel="t [s]", ylabel="|gamma_i(t)| [rad/s]", title=f"Impedance error of agent {i}")
        ax.grid(True, alpha=0.3)
        ax.legend()
        written += _save(fig, out, f"gamma_agent{i}")

        fig, ax = plt.subplots(figsize=(6.4, 4.0), layout="constrained")
        tau = trials[last][f"agent{i}/tau"]
        ax.plot(trials[last]["t"][: len(tau)], np.linalg.norm(tau, axis=1), lw=1, label=f"k = {last}")
        ax.set(xlabel="t [s]", ylabel="|tau_i(t)| [N m]", title=f"Applied torque of agent {i}, last iteration")
        ax.grid(True, alpha=0.3)
        ax.legend()
        written += _save(fig, out, f"torque_agent{i}")

    fig, ax = plt.subplots(figsize=(6.4, 3.4), layout="constrained")
    k, T_k = results.series(results.agents[0], "trial_length")
    colours = [EARLY_STYLE.get(ends.kind_of(early[it]), ("", "k"))[1] if it in early else "tab:blue" for it in k]
    ax.bar(k, T_k, width=0.8, color=colours)
    from matplotlib.patches import Patch

    # the legend's own patches: an empty bar series has no colour of its own to show
    handles = [Patch(color="tab:blue", label="complete")] if len(early) < len(k) else []
    handles += [Patch(color=EARLY_STYLE.get(kind, ("", "k"))[1], label=f"ended early: {kind}")
                for kind in sorted({ends.kind_of(t) for t in early.values()})]
    handles.append(ax.axhline(results.experiment.T, color="k", lw=0.8, ls="--", label="T"))
    ax.set(xlabel="iteration k", ylabel="T_k [s]", title="Trial lengths")
    ax.xaxis.get_major_locator().set_params(integer=True)
    ax.legend(handles=handles, fontsize=8)
    written += _save(fig, out, "trial_lengths")
    return written


def _mark_early(ax, results: Results, early: dict[int, str], column: str) -> None:
    """A marker per early-ended trial, at its worst agent's value, one legend entry per cause."""
    seen: set[str] = set()
    for k, text in sorted(early.items()):
        kind = ends.kind_of(text)
        marker, colour = EARLY_STYLE.get(kind, ("o", "k"))
        y = max(r[column] for r in results.rows if r["iteration"] == k)
        ax.plot([k], [y], marker, color=colour, ms=9, mew=2, ls="none",
                label=f"ended early: {kind}" if kind not in seen else None)
        seen.add(kind)
