"""A results folder as one MATLAB file (``dilic export DIR --mat FILE``).

One struct per trial whose time series the folder kept, one per agent inside it,
every array a column (samples down), with the resolved configuration, the
metrics of every trial and the units. In MATLAB::

    r = load('run.mat');
    plot(r.trials.k0003.t, r.trials.k0003.agent2.gamma)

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

from ..core.metrics import columns
from .folder import Results

UNITS = {
    "t": "s", "q": "rad", "qd": "rad/s", "tau_l": "N m", "tau": "N m", "gamma": "rad/s", "delta": "rad/s",
    "alpha": "1", "theta": "regressor parameters (the arm model's)", "sigma": "N m", "r": "rad/s^2",
}
# what the per-trial, per-agent arrays are (ALGORITHM.md sections 4, 5 and 8)
MEANING = {
    "q": "joint angles at t_s", "qd": "joint speeds at t_s", "tau_l": "filter state tau_l at t_s",
    "tau": "applied torque of the sample", "gamma": "impedance error at t_s", "delta": "neighbourhood error",
    "alpha": "learned input-gain scale (profile after the trial)", "theta": "learned dynamics (profile)",
    "sigma": "learned disturbance (profile)", "r": "learned reference drive (profile; 0 for a leader)",
}


def mat_contents(res: Results) -> dict:
    """The dict ``scipy.io.savemat`` writes: nested dicts become MATLAB structs."""
    metrics: dict = {}
    for c in columns(res.rows):
        vals = [r.get(c, float("nan")) for r in res.rows]
        metrics[c] = np.array(vals, dtype=object) if c == "status" else np.array(vals, dtype=float)
    trials = {}
    for k in res.iterations:
        try:
            z = res.trial(k)
        except FileNotFoundError:
            continue  # the folder kept only every n-th trial's time series
        trial: dict = {"t": z["t"], "iteration": int(z["iteration"]), "samples_drawn": int(z["samples_drawn"])}
        for i in res.agents:
            agent = {}
            for key, v in z.items():
                m = re.fullmatch(rf"agent{i}/(\w+)", key)
                if m:
                    agent[m.group(1)] = v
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
