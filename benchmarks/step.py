"""Microseconds per agent-step of the in-process engines, in one run on this machine.

    .venv/bin/python benchmarks/step.py [--iterations K] [--baseline REV] [--paper-iterations 50]

Prints:
  * cold start: the kernels' compile time with an empty numba cache (a fresh
    process, NUMBA_CACHE_DIR pointing at a new folder), and the same process
    start with the cache warm;
  * the paper's experiment with fixed full-length trials (every iteration runs
    S samples): wall time per agent-step of the team engine (the compiled loop)
    and of the services engine (one agent service each on the in-memory bus),
    trials 2-K, each with its Q-filter, report and metrics; and the compiled
    loop alone;
  * the same figure for the plain-float path of commit REV (default 813f347, the
    last before the kernels), run from a git worktree in this same run, so the
    ratios compare like with like on this noisy machine;
  * the compiled per-sample call the agent service makes (law, plant, filter);
  * the paper's experiment (--paper-iterations, dt = 1 ms, its random trial
    lengths, no results folder) wall time with each engine;
  * the arms of examples/ (services engine, full trials, as the paper's above), and the URDF
    pairs in the team engine too (the compiled chain kernels):
    us per agent-step of the paper's pair (built-in plant, fused kernel), the same
    pair with MuJoCo as the plant, the 3-link URDF pair and the Panda pair; and the
    plant's step alone, built-in against MuJoCo.
Record the figures in docs/benchmarks.md with the configuration printed.
"""

from __future__ import annotations

import argparse
import os
import platform
import subprocess
import sys
import tempfile
import textwrap
import time
import timeit
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent


def engine_figures(engine: str, iterations: int) -> tuple[float, float]:
    """(us per agent-step over whole trials 2-K, median) for the paper's experiment with full trials."""
    from dilic.agents import config
    from dilic.agents.services.simulate import simulate

    exp = config.load(None, [f"iterations={iterations}", 'trial_length={kind="fixed"}'])
    marks = [time.perf_counter()]
    simulate(experiment=exp, engine=engine, on_trial=lambda r, rows: marks.append(time.perf_counter()))
    trials = np.diff(marks[1:])  # trial 2 on: no set-up in them
    steps = exp.samples * len(exp.agents)
    return float(trials.min() / steps * 1e6), float(np.median(trials) / steps * 1e6)


def arm_figures(name: str | None, iterations: int, *overrides: str, engine: str = "services") -> float:
    """us per agent-step (best of trials 2-K) of an example's pair in an engine, full trials."""
    from dilic.agents import config
    from dilic.agents.services.simulate import simulate

    path = ROOT / "examples" / f"{name}.toml" if name else None
    exp = config.load(path, [f"iterations={iterations}", 'trial_length={kind="fixed"}', *overrides])
    marks = [time.perf_counter()]
    simulate(experiment=exp, engine=engine, on_trial=lambda r, rows: marks.append(time.perf_counter()))
    return float(np.diff(marks[1:]).min() / (exp.samples * len(exp.agents)) * 1e6)


def plant_step(repeat: int) -> tuple[float, float]:
    """us per step of the built-in two-link plant and of MuJoCo's (examples/arms/two_link.xml)."""
    from dilic.agents import config
    from dilic.agents.core import arms, tables
    from dilic.agents.services.coordinator import agent_slice

    out = []
    for name in (None, "paper_mujoco"):
        exp = config.load(ROOT / "examples" / f"{name}.toml" if name else None)
        c = agent_slice(exp, 1)
        tb = tables.build(c)
        _, plant = arms.build(c.arm, c.dt, tb.tab)
        q, qd, tau, qn, qdn = np.array([0.3, 0.5]), np.array([0.1, 0.2]), np.array([1.0, 2.0]), np.zeros(2), np.zeros(2)
        step = plant.step
        plant.step(0, q, qd, tau, qn, qdn)
        out.append(min(timeit.repeat(lambda: step(5, q, qd, tau, qn, qdn), number=repeat, repeat=5)) / repeat * 1e6)
    return out[0], out[1]


def loop_alone(iterations: int) -> float:
    """us per agent-step of kernels.team_trial by itself (no filter, report or metrics)."""
    from dilic.agents import config
    from dilic.agents.core import kernels
    from dilic.agents.transport.bus import InMemoryBus
    from dilic.agents.services.coordinator import Coordinator
    from dilic.agents.services.team import TeamEngine

    exp = config.load(None, ["iterations=2", 'trial_length={kind="fixed"}'])
    bus = InMemoryBus()
    co = Coordinator(experiment=exp, bus=bus)
    co.serve()
    team = TeamEngine(coordinator=co, bus=bus)
    real, best = kernels.team_trial, []

    def timed(*args):
        t0 = time.perf_counter()
        out = real(*args)
        best.append(time.perf_counter() - t0)
        return out

    kernels.team_trial = timed
    try:
        for k in range(1, iterations + 1):
            team.run_trial(co.start(k))
            co.result()
    finally:
        kernels.team_trial = real
    return min(best) / (exp.samples * len(exp.agents)) * 1e6


def service_call(repeat: int) -> float:
    """us per kernels.two_link_sample call as the agent service makes it (one neighbour)."""
    from dilic.agents.core import kernels
    from dilic.agents.core.impedance import split
    from dilic.agents.core.law import Profiles
    from dilic.agents.core.tables import gains_array

    S = 1000
    X = np.array([[[0.37, 0.54], [0.4, -0.1], [0.1, 0.2], [0.0, 0.0]], [[0.3, 0.5], [0.2, 0.1], [0.0, 0.1], [0.01, 0.02]]])
    p = Profiles.initial(S, 2, 3)
    g = gains_array(split([1.0, 1.0], [15.5, 15.5], [7.5, 7.5]), [10.0, 10.0])
    rates = np.array([0.1, 0.5, 1.0, 10.0, 0.1, 20.0, 20.0, 20.0, 50.0, 1.0, 1.0, 0.0])
    args = (7, X, 0, np.array([1]), np.array([1.0]), np.array([1.0]), np.array([[-0.1, -0.1]]), np.zeros(3), np.zeros((0, 3, 2)),
            np.zeros((2 * S + 1, 2, 2)), g, rates, np.array([0.75, 0.5, 1.0, 14.715, 4.905, 9.81]), 0.001,
            p.alpha, p.theta, p.sigma, p.r, np.zeros((S, 5, 2)), np.zeros((4, 2)), np.zeros((3, 3)))
    kernels.two_link_sample(*args)
    return min(timeit.repeat(lambda: kernels.two_link_sample(*args), number=repeat, repeat=5)) / repeat * 1e6


def paper_wall(engine: str, iterations: int) -> float:
    from dilic.agents import config
    from dilic.agents.services.simulate import simulate

    exp = config.load(None, [f"iterations={iterations}"])
    t0 = time.perf_counter()
    simulate(experiment=exp, engine=engine)
    return time.perf_counter() - t0


def cold_start() -> tuple[float, float]:
    """(seconds to compile the kernels with an empty cache, seconds with the cache warm), each in a fresh process."""
    code = ("import time; t = time.perf_counter(); from dilic.agents.studies.sweep import warm_cache; warm_cache(); "
            "print(time.perf_counter() - t)")
    with tempfile.TemporaryDirectory() as cache:
        env = {**os.environ, "NUMBA_CACHE_DIR": cache}
        cold = float(subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                                    check=True).stdout.split()[-1])
        warm = float(subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                                    check=True).stdout.split()[-1])
    return cold, warm


def baseline(rev: str, iterations: int) -> str:
    """The in-process figure of commit ``rev``'s own benchmark, run from a git worktree:
    the installed dilic is hidden and the worktree's folders are mapped to dilic.*."""
    with tempfile.TemporaryDirectory() as tmp:
        tree = Path(tmp) / "tree"
        subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "--detach", str(tree), rev], check=True,
                       capture_output=True)
        try:
            shim = Path(tmp) / "shim" / "dilic"
            shim.mkdir(parents=True)
            for name in ("agents", "protocol", "cli"):
                (shim / name).symlink_to(tree / name)
            code = textwrap.dedent(f"""
                import runpy, sys
                sys.meta_path[:] = [f for f in sys.meta_path if "editable" not in repr(f)]
                sys.path.insert(0, {str(shim.parent)!r})
                sys.argv = ["step.py", "--iterations", "{iterations}", "--repeat", "2000"]
                runpy.run_path({str(tree / "benchmarks" / "step.py")!r}, run_name="__main__")
            """)
            out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=tmp)
            if out.returncode != 0:
                return f"(the baseline did not run: {out.stderr.strip().splitlines()[-1]})"
            return next(ln for ln in out.stdout.splitlines() if ln.startswith("in-process simulation"))
        finally:
            subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(tree)], capture_output=True)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--iterations", type=int, default=5, help="full-length trials per engine")
    ap.add_argument("--paper-iterations", type=int, default=50)
    ap.add_argument("--baseline", default="813f347", help="the commit whose plain-float path is measured too")
    ap.add_argument("--repeat", type=int, default=100000, help="calls of the per-sample kernel")
    ap.add_argument("--arms-only", action="store_true", help="only the figures of the arms of examples/")
    args = ap.parse_args()
    if args.arms_only:
        return arms_section(args)
    import numba

    print(f"python {platform.python_version()}, numpy {np.__version__}, numba {numba.__version__}, "
          f"{platform.machine()}, {os.cpu_count()} cores")
    cold, warm = cold_start()
    print(f"cold start (a fresh process, compile and run a 10-sample trial): {cold:.1f} s with an empty numba "
          f"cache, {warm:.1f} s with it warm")
    team, team_med = engine_figures("team", args.iterations)
    services, services_med = engine_figures("services", args.iterations)
    alone = loop_alone(args.iterations)
    print(f"paper experiment, {args.iterations} full trials of 12000 samples, 2 agents, us per agent-step "
          f"(best of trials 2-{args.iterations}; median):")
    print(f"  team engine      {team:6.2f} ({team_med:.2f})   of which the compiled loop alone {alone:.2f}")
    print(f"  services engine  {services:6.2f} ({services_med:.2f})")
    line = baseline(args.baseline, args.iterations)
    print(f"  plain floats at {args.baseline}: {line}")
    try:
        old = float(line.split(": ")[1].split(" us")[0])
        print(f"  ratios: team engine {old / team:.1f}x the agent-steps per second of {args.baseline}, "
              f"services engine {old / services:.1f}x")
    except (IndexError, ValueError):
        pass
    print(f"per-sample call of the agent service (law + plant + filter, compiled): {service_call(args.repeat):.2f} us")
    for engine in ("team", "services"):
        print(f"paper experiment, {args.paper_iterations} iterations, dt = 1 ms, no results folder, "
              f"{engine} engine: {paper_wall(engine, args.paper_iterations):.2f} s")
    arms_section(args)


def arms_section(args) -> None:
    print(f"arms of examples/, services engine, {args.iterations} full trials of 12000 samples, 2 agents, "
          f"us per agent-step (best of trials 2-{args.iterations}):")
    figures = {}
    for label, name in (("paper's pair, built-in plant", None), ("paper's pair, MuJoCo plant", "paper_mujoco"),
                        ("3-link URDF pair", "three_link"), ("Panda pair (7 joints)", "panda")):
        figures[name] = arm_figures(name, args.iterations)
        print(f"  {label:30s} {figures[name]:6.2f}")
    with tempfile.TemporaryDirectory() as tmp:  # the same MJCF with MuJoCo's RK4 integrator
        rk4 = Path(tmp) / "two_link_rk4.xml"
        rk4.write_text((ROOT / "examples" / "arms" / "two_link.xml").read_text().replace(
            'integrator="implicitfast"', 'integrator="RK4"'))
        figures["rk4"] = arm_figures("paper_mujoco", args.iterations, f'arm.mjcf="{rk4}"')
    print(f"  {'paper, MuJoCo plant, RK4':30s} {figures['rk4']:6.2f}")
    print(f"the URDF pairs in the team engine (compiled chain kernels), us per agent-step:")
    for label, name in (("3-link URDF pair", "three_link"), ("Panda pair (7 joints)", "panda")):
        team = arm_figures(name, args.iterations, engine="team")
        print(f"  {label:30s} {team:6.2f}   ({figures[name] / team:.1f}x the services engine's)")
    print(f"  MuJoCo / built-in: {figures['paper_mujoco'] / figures[None]:.2f}x (implicitfast, the example's), "
          f"{figures['rk4'] / figures[None]:.2f}x (RK4)")
    own, mj = plant_step(args.repeat)
    print(f"plant step alone: built-in {own:.2f} us, MuJoCo {mj:.2f} us ({mj / own:.1f}x)")


if __name__ == "__main__":
    main()
