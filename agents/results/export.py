"""A results folder as one MATLAB file (``dilic export DIR --mat FILE``).

One struct per trial whose time series the folder kept, one per agent inside it,
every array a column (samples down), with the experiment as numbers (dt, T, the
agents, leaders, edges, offsets, joint names) and as its TOML text, the metrics of
every trial and the units. Every number is a double: MATLAB and Octave compute
with integer classes in their own rounding (int64(1889) * 0.001 is 2), so
iterations and sample counts are stored as doubles too. In MATLAB::

    r = load('run.mat');
    x = r.trials.k0003;
    plot(x.t, x.agent2.gamma)             % S_k rows: the samples the trial ran
    plot(x.t_profile, x.agent2.alpha)     % S rows: the learned profiles cover the nominal trial
    e = x.agent2.q - x.q0 - r.offsets(2, :);
    gamma = (x.agent2.qd - x.q0d) + x.Lambda' .* e + x.agent2.tau_l;   % = x.agent2.gamma (eq. 12)

A URDF agent's ``models.agentI`` says what its theta means: theta(k) multiplies
column ``columns(k)`` (from 1) of Pinocchio's joint-torque regressor divided by
``column_scale(k)``, seen through the input scale D; ``theta_model`` is the URDF's
own value.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np

from ..core.arms import TWO_LINK_JOINTS
from ..core.metrics import columns, reference_table, sample_times
from .folder import Results

UNITS = {
    "t": "s", "t_profile": "s", "dt": "s", "T": "s", "q0": "rad", "q0d": "rad/s", "offsets": "rad",
    "Lambda": "1/s", "q": "rad", "qd": "rad/s",
    # gamma = e' + Lambda e + tau_l (eq. 12) adds tau_l to a speed: the filter state is in rad/s
    "tau_l": "rad/s", "tau": "N m", "gamma": "rad/s", "delta": "rad/s",
    "alpha": "1", "theta": "regressor parameters (the arm model's)", "sigma": "N m", "r": "rad/s^2",
}
# what the fields are (ALGORITHM.md sections 3, 4, 5 and 8)
MEANING = {
    "dt": "sample time", "T": "nominal trial length", "samples": "S, samples of the nominal trial (T / dt)",
    "agents": "the agents' ids, in the order of the rows of offsets and joints",
    "leaders": "the agents that know the reference", "edges": "one row [i j a_ij] per undirected edge",
    "offsets": "formation offset eps_i0 of each agent (a row per agent)",
    "joints": "each agent's joint names (a row per agent)",
    "t": "t_s = s dt of the samples the trial ran (S_k rows)",
    "t_profile": "t_s of the learned profiles' samples (S rows, the nominal trial)",
    "iteration": "k", "samples_drawn": "S_k drawn for the trial (it ran rows(t): fewer if it ended early)",
    "q0": "reference q_0(t_s)", "q0d": "reference speed q_0'(t_s)", "Lambda": "Lambda of the trial (per joint)",
    "q": "joint angles at t_s", "qd": "joint speeds at t_s",
    "tau_l": "filter state tau_l at t_s (tau_l' = K_F tau_e - Gamma tau_l, eq. 11)",
    "tau": "applied torque of the sample", "gamma": "impedance error at t_s (eq. 12)",
    "delta": "neighbourhood error", "base": "the trial whose learned profiles this one started from",
    "alpha": "learned input-gain scale (profile after the trial)", "theta": "learned dynamics (profile)",
    "sigma": "learned disturbance (profile)", "r": "learned reference drive (profile; 0 for a leader)",
}


def _double(v: np.ndarray) -> np.ndarray:
    """A numeric array as doubles (integers and booleans too); text as it is."""
    v = np.asarray(v)
    return v.astype(np.float64) if v.dtype.kind in "biuf" else v


def _joint_names(res: Results, models: dict) -> np.ndarray:
    """(agents, n) cell of the joint names, from each URDF agent's arms/agent-I.json."""
    exp = res.experiment
    rows = []
    for a in exp.agents:
        info = models.get(f"agent{a.id}")
        rows.append(list(info["joints"]) if info is not None else
                    list(TWO_LINK_JOINTS) if exp.arm_of(a.id).model == "two_link" else
                    [f"joint{j + 1}" for j in range(exp.n)])
    cells = np.empty((len(rows), exp.n), dtype=object)
    for r, names in enumerate(rows):
        cells[r, :] = names
    return cells


def mat_contents(res: Results) -> dict:
    """The dict ``scipy.io.savemat`` writes: nested dicts become MATLAB structs."""
    exp = res.experiment
    metrics: dict = {}
    for c in columns(res.rows):
        vals = [r.get(c, float("nan")) for r in res.rows]
        metrics[c] = np.array(vals, dtype=object) if c == "status" else np.array(vals, dtype=float)
    q0, q0d = reference_table(exp.reference, exp.samples, exp.dt)
    t_profile = sample_times(exp.samples, exp.dt)
    trials = {}
    for k in res.iterations:
        try:
            z = res.trial(k)
        except FileNotFoundError:
            continue  # the folder kept only every n-th trial's time series
        S_k = len(z["t"])
        trial: dict = {"t": _double(z["t"]), "t_profile": t_profile,
                       "iteration": float(z["iteration"]), "samples_drawn": float(z["samples_drawn"]),
                       "q0": q0[:S_k], "q0d": q0d[:S_k], "Lambda": np.array(exp.gains_at(k).lam, dtype=float)}
        for i in res.agents:
            agent = {}
            for key, v in z.items():
                m = re.fullmatch(rf"agent{i}/(\w+)", key)
                if m:
                    agent[m.group(1)] = _double(v)
            trial[f"agent{i}"] = agent
        trials[f"k{k:04d}"] = trial
    models = {}  # what each URDF agent's theta means (results/arms/agent-I.json)
    for path in sorted((res.out / "arms").glob("agent-*.json")):
        info = json.loads(path.read_text())
        models[f"agent{info['agent']}"] = {
            "joints": np.array(info["joints"], dtype=object),
            "columns": np.array(info["columns"], dtype=float) + 1.0,  # MATLAB's indices, from 1
            "column_scale": np.array(info["column_scale"], dtype=float),
            "input_scale": np.array(info["input_scale"], dtype=float),
            "theta_model": np.array(info["theta_model"], dtype=float),
        }
    return {
        "config": (res.out / "config.toml").read_text(),
        "dt": float(exp.dt), "T": float(exp.T), "samples": float(exp.samples),
        "agents": np.array([a.id for a in exp.agents], dtype=float),
        "leaders": np.array(sorted(exp.leaders), dtype=float),
        "edges": np.array([[i, j, w] for i, j, w in exp.edges], dtype=float).reshape(-1, 3),
        "offsets": np.array([a.offset for a in exp.agents], dtype=float).reshape(len(exp.agents), exp.n),
        "joints": _joint_names(res, models),
        "models": models,
        "units": UNITS, "meaning": MEANING,
        "metrics": metrics,
        "trials": trials,
    }


def write_mat(res: Results, path: Path) -> int:
    """Write ``path``; returns how many trials' time series it holds."""
    from scipy.io import savemat

    contents = mat_contents(res)
    savemat(str(path), contents, do_compression=True, oned_as="column", long_field_names=True)
    return len(contents["trials"])
