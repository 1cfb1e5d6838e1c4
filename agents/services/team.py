"""The team engine: every agent of an in-process run in one compiled loop.

It drives the same compiled per-sample kernel as the agent service
(``kernels.two_link_sample``), built from the same configuration slices and
tables, and speaks to the same :class:`Coordinator` with the same messages
(Halted, then AgentReport), so the results folder is byte for byte the one the
agent services write, while a sample of the whole team costs one compiled call
instead of a message per agent. For the arms whose model and plant are compiled:
the paper's 2-link arm on its own model (``kernels.team_trial``) and any URDF arm on
its own model (``chain_team.team_chain_trial``, the chain kernels of
``dilic.agents.core.chain``), a team of one kind or the other; a MuJoCo or adapter
plant runs in the services engine.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from dilic.protocol import keys
from dilic.protocol.messages import AgentConfig, Halted, Message, TrialEnd, TrialStart

from ..config.experiment import Experiment
from ..core import arms, chain_team, ends, kernels, tables
from ..core.impedance import split
from ..core.law import Profiles, load_q_filter
from ..errors import DilicError
from ..results.storage import Checkpoint, load_checkpoint, save_checkpoint
from ..transport.bus import InMemoryBus
from .checkpointer import resumable
from .coordinator import Coordinator
from .runner import PathScale, initial_profiles, learned_profiles, trial_gains, trial_report


def uncompiled(exp: Experiment) -> list[int]:
    """Agents whose arm the team engine cannot run: a plant other than the model's own
    (MuJoCo, an adapter), and in a team of two-link arms, any URDF arm (one compiled
    loop is for one kind of arm)."""
    kinds = {exp.arm_of(a.id).model for a in exp.agents}
    mixed = len(kinds) > 1
    return [a.id for a in exp.agents
            if exp.arm_of(a.id).plant != "model" or (mixed and exp.arm_of(a.id).model == "urdf")]


def team_refusal(exp: Experiment) -> str | None:
    """Why the team engine cannot run ``exp`` (None: it can), to refuse before anything starts."""
    others = uncompiled(exp)
    if not others:
        return None
    arm = exp.arm_of(others[0])
    return (f"the team engine runs arms on their own model, a team of two-link or of URDF arms; agents {others} "
            f"have model = {arm.model!r}, plant = {arm.plant!r} (a plant called from Python each sample, or a "
            f"team of both kinds): run them with --engine services (the default for such teams)")


@dataclass
class _Member:
    config: AgentConfig
    tables: tables.AgentTables
    checkpoint: Path | None
    profiles: Profiles
    before: Profiles | None = None
    last_iteration: int = 0


class TeamEngine:
    """Every agent of the experiment served by ``coordinator`` (on ``bus``), stepped together."""

    def __init__(self, *, coordinator: Coordinator, bus: InMemoryBus, checkpoints: dict[int, Path] | None = None) -> None:
        self.co, self.bus = coordinator, bus
        exp = coordinator.exp
        refusal = team_refusal(exp)
        if refusal:
            raise DilicError(refusal)
        self.members: list[_Member] = []
        for a in exp.agents:
            c = bus.request(keys.agent_config(exp.name, a.id))
            tb = tables.build(c)
            cp = (checkpoints or {}).get(a.id)
            m = _Member(config=c, tables=tb, checkpoint=cp, profiles=initial_profiles(c, arms.params(c.arm), tb))
            saved = load_checkpoint(cp) if cp is not None else None
            if saved is not None and resumable(saved, c):
                m.profiles, m.before, m.last_iteration = saved.profiles, saved.before, saved.iteration
            self.members.append(m)
        if any(m.config.q_filter.f_q > 0 for m in self.members):
            load_q_filter()
        row = {m.config.agent: i for i, m in enumerate(self.members)}
        tbs = [m.tables for m in self.members]
        self._ptr = np.cumsum([0] + [len(tb.neighbours) for tb in tbs]).astype(np.int64)
        self._nbr = np.array([row[j] for tb in tbs for j in tb.neighbours], dtype=np.int64)
        n = tbs[0].n
        self._w = np.concatenate([tb.w for tb in tbs])
        self._wg = np.concatenate([tb.wg for tb in tbs])
        self._eps = np.concatenate([tb.eps for tb in tbs]).reshape(-1, n)
        stack = lambda name: np.ascontiguousarray(np.stack([getattr(tb, name) for tb in tbs]))  # noqa: E731
        self._lead, self._tab, self._arm = stack("lead"), stack("tab"), stack("arm")
        self._q_min, self._q_max, self._qd_max, self._x0 = stack("q_min"), stack("q_max"), stack("qd_max"), stack("x0")
        self._chains = None  # a team of URDF arms: their compiled chains, regressor columns and scales
        models = [None] * len(self.members)
        if self.members[0].config.arm.model == "urdf":
            models = [arms.urdf_model(m.config.arm) for m in self.members]
            self._p = np.array([md.p for md in models], dtype=np.int64)
            pmax = int(self._p.max())
            self._chains = np.ascontiguousarray(np.stack([md.chain for md in models]))
            # scratch of each agent's regressor and of its plant, apart as in the agent service
            self._works = np.ascontiguousarray(np.stack([np.stack([md.work, md.work]) for md in models]))
            self._cols = np.zeros((N := len(models), pmax), dtype=np.int64)
            self._inv = np.zeros((N, pmax))
            for i, md in enumerate(models):
                self._cols[i, :md.p], self._inv[i, :md.p] = md.columns, md._inv
        # each agent's D along its path (input_path), from M(q) of its model
        self._path = [PathScale(m.config, m.tables,
                                arms.inertia_function(m.config.arm, md) if m.config.input_path else None)
                      for m, md in zip(self.members, models)]
        self._end: TrialEnd | None = None
        bus.subscribe(keys.trial_end(exp.name), self._on_end)

    def _on_end(self, key: str, msg: Message) -> None:
        self._end = msg

    def run_trial(self, start: TrialStart) -> None:
        """Trial ``start.iteration``: step the team, then halt, learn and report as each agent service would."""
        ms, tbs, N = self.members, [m.tables for m in self.members], len(self.members)
        S, n = tbs[0].samples, tbs[0].n
        S_k = min(start.samples, S)
        if self.co.halt_at is not None:  # a stop for a given sample, sent before the trial ran
            S_k = min(S_k, self.co.halt_at)
        for m in ms:
            if start.iteration == m.last_iteration and m.before is not None:  # a resumed run redoes this trial
                m.profiles, m.last_iteration = m.before, start.iteration - 1
        prev, base = [m.profiles for m in ms], [m.last_iteration for m in ms]
        for m in ms:
            m.before = m.profiles
        gains = split(start.M_d, start.C_d, start.K_d)
        per = [trial_gains(m.config, m.tables, gains, start.P, f(p.pose)) for m, p, f in zip(ms, prev, self._path)]
        # sample s of agent i uses g[i, s // gstep[i]]: along a path one block of gains per
        # gstep[i] samples, else one block (gstep[i] > S); the blocks an agent does not use
        # are never written (zeros not yet touched take no memory)
        B = max(x.shape[0] if step else 1 for x, step in per)
        g = np.zeros((N, B) + per[0][0].shape[-2:])
        gstep = np.empty(N, dtype=np.int64)
        for i, (x, step) in enumerate(per):
            if step:
                g[i, :x.shape[0]], gstep[i] = x, step
            else:
                g[i, 0], gstep[i] = x, S + 1
        ref = np.zeros((N, S, 3, n))
        for i, tb in enumerate(tbs):
            if tb.leader:
                ref[i] = tb.ref(gains)
        prof = {name: np.ascontiguousarray(np.stack([getattr(p, name) for p in prev]))
                for name in ("alpha", "sigma", "r")}
        p = [pr.theta.shape[1] for pr in prev]
        prof["theta"] = np.zeros((N, S, max(p)))  # padded past each agent's p (never read there)
        for i, pr in enumerate(prev):
            prof["theta"][i, :, :p[i]] = pr.theta
        traj = np.zeros((N, S_k, 5, n))
        codes = np.zeros(N, dtype=np.int64)
        X, Xn = self._x0.copy(), np.zeros_like(self._x0)
        rates = np.ascontiguousarray(np.stack([tables.trial_rates(m.config, m.tables, gains, start.P) for m in ms]))
        args = (S_k, X, Xn, self._ptr, self._nbr, self._w, self._wg, self._eps, self._lead, ref, self._tab, g, gstep,
                rates)
        if self._chains is None:
            done = kernels.team_trial(*args, self._arm, tbs[0].dt, prof["alpha"], prof["theta"], prof["sigma"],
                                      prof["r"], traj, self._q_min, self._q_max, self._qd_max, codes)
        else:
            done = chain_team.team_chain_trial(
                *args, tbs[0].dt, prof["alpha"], prof["theta"], prof["sigma"], prof["r"], traj, self._q_min,
                self._q_max, self._qd_max, codes, self._chains, self._works, self._cols, self._inv, self._p,
                np.zeros((N, n, prof["theta"].shape[2])), np.zeros((N, 3, n)))
        written = done + 1 if done < S_k else S_k
        name = self.co.exp.name
        for i, m in enumerate(ms):
            cause = None
            if codes[i]:
                cause = ends.breach(m.config.agent, int(codes[i]), done, m.config.arm, Xn[i, 0], Xn[i, 1])
            self.bus.publish(keys.agent_halted(name, m.config.agent), Halted(
                experiment=name, iteration=start.iteration, nonce=start.nonce, agent=m.config.agent, samples=done,
                cause=cause, heard=[]))
        self._end = None
        self.bus.poll()
        end = self._end
        for i, m in enumerate(ms):
            c = m.config
            mine = {k: v[i].copy() for k, v in prof.items()}
            mine["theta"] = np.ascontiguousarray(prof["theta"][i, :, :prev[i].theta.shape[1]])
            pose = None if prev[i].pose is None else prev[i].pose.copy()
            p = learned_profiles(c, Profiles(**mine, pose=pose), prev[i], samples=end.samples, written=written,
                                 status=end.status, q=traj[i, :, 0])
            m.profiles, m.last_iteration = p, start.iteration
            if m.checkpoint is not None:
                save_checkpoint(m.checkpoint, Checkpoint(iteration=start.iteration, run=c.run, profiles=p,
                                                         before=m.before))
            self.bus.publish(keys.agent_report(name, c.agent), trial_report(
                c, iteration=start.iteration, nonce=start.nonce, samples=end.samples, status=end.status, base=base[i],
                traj=traj[i],
                profiles=p))
        self.bus.poll()
