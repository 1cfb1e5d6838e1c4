"""Paced trials: how well this machine keeps a 1 kHz control rate.

    .venv/bin/python benchmarks/realtime.py [--seconds 600] [--sizes 2 8] [--rt-priority 80] [--floor-only]

All in one run, so the figures compare:
  * the floor: one process sleeping to absolute 1 ms deadlines as a paced agent
    does (dilic.agents.transport.realtime.sleep_until, 100 us awake), nothing else: the
    lateness of its wake-ups and the share later than a period, which no agent
    on this machine can beat;
  * for each team size N (ring, agent 1 the only leader, the paper's arms):
    trials of 12 s (the paper's T) paced at 1 kHz for --seconds in all, every
    agent its own process over Zenoh (peer mesh on loopback, or with the setting
    ll the low-latency transport over Unix sockets), the coordinator
    in this process; per agent the periods, the missed ones and the lateness
    (median of the trials' p50, worst p99, max), from metrics.csv's columns.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from dilic.agents import config
from dilic.agents.transport import realtime
from dilic.agents.services.node import CoordinatorNode
from dilic.agents.transport.zenoh_bus import ZenohBus

sys.path.insert(0, str(Path(__file__).parent))
from zenoh_lockstep import _layout, reap, team  # noqa: E402


def floor(seconds: float, rt_priority: int | None = None, period: int = 1_000_000, spin: int = 100_000) -> dict:
    problems = realtime.prepare(rt_priority=rt_priority)
    if problems:
        print("floor:", *problems)
    n = int(seconds * 1e9 / period)
    late = np.zeros(n, dtype=np.int64)
    t = time.monotonic_ns() + period
    for i in range(n):
        realtime.sleep_until(t, spin)
        late[i] = time.monotonic_ns() - t
        t += period
    return {"p50": np.percentile(late, 50) / 1e3, "p99": np.percentile(late, 99) / 1e3, "max": late.max() / 1e3,
            "over": float((late > period).mean())}


def paced(exp: config.Experiment, rate: float, rt_priority: int | None, pin: bool = False,
          layout: str = "mesh") -> list[dict]:
    """One paced trial of ``exp``; the metrics rows (with the timing columns) of each agent."""
    procs = []
    with tempfile.TemporaryDirectory() as tmp:
        conf, agent_opts = _layout(exp, layout, Path(tmp), [])
        bus = ZenohBus(conf, open_timeout=10)
        try:
            node = CoordinatorNode(experiment=exp, bus=bus, out=None, rate=rate, hold=200)
            rt = ["--rt-priority", str(rt_priority)] if rt_priority else []
            for n, (a, opts) in enumerate(zip(exp.agents, agent_opts)):
                cpus = ["--cpus", str(n % os.cpu_count())] if pin else []
                procs.append(subprocess.Popen(
                    [sys.executable, "-m", "dilic.cli.main", "agent", "--id", str(a.id), "--experiment", exp.name,
                     *opts, *rt, *cpus, "--checkpoint", str(Path(tmp) / f"agent-{a.id}.npz")],
                    stdin=subprocess.DEVNULL))
            return node.run(join_timeout=120)
        finally:
            bus.close()
            reap(procs)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=600.0, help="length of each paced trial (and of the floor)")
    ap.add_argument("--sizes", type=int, nargs="+", default=[2, 8])
    ap.add_argument("--rt-priority", type=int, default=None, help="agents under SCHED_FIFO at this priority")
    ap.add_argument("--floor-only", action="store_true")
    ap.add_argument("--settings", nargs="+", default=["plain"],
                    help="agent settings to run in turns: plain, rt (SCHED_FIFO at --rt-priority, default 80), "
                         "pin (agent i on CPU i-1 mod CPUs), rt+pin, ll (the low-latency transport over Unix "
                         "sockets; with the others: rt+ll, ...)")
    args = ap.parse_args()
    f = floor(min(args.seconds, 60.0), args.rt_priority)
    rt = f", SCHED_FIFO {args.rt_priority}" if args.rt_priority else ""
    print(f"floor (one process{rt}, 1 ms absolute deadlines, {min(args.seconds, 60.0):g} s): wake-up lateness p50 "
          f"{f['p50']:.1f} us, p99 {f['p99']:.1f} us, max {f['max']:.0f} us; {100 * f['over']:.3f} % later than "
          "a period")
    if args.floor_only:
        return
    print(f"{'N':>3} {'agent':>5} {'periods':>8} {'missed':>7} {'missed %':>9} {'p50 us':>7} {'p99 us':>7} "
          f"{'max us':>8}")
    for N, setting in [(N, st) for N in args.sizes for st in args.settings]:
        exp = team(N, 12_000, iterations=max(1, round(args.seconds / 12)))
        rt = (args.rt_priority or 80) if "rt" in setting else args.rt_priority
        rows = paced(exp, 1000.0, rt, pin="pin" in setting, layout="lowlatency" if "ll" in setting else "mesh")
        print(f"{N:>3} settings: {setting}")
        early = sorted({r["status"] for r in rows} - {"complete"})
        for i in sorted({r["agent"] for r in rows}):
            rs = [r for r in rows if r["agent"] == i]
            periods, missed = sum(r["periods"] for r in rs), sum(r["missed_periods"] for r in rs)
            print(f"{N:>3} {i:>5} {periods:>8} {missed:>7} {100 * missed / max(periods, 1):>9.3f} "
                  f"{np.median([r['lateness_p50_us'] for r in rs]):>7.0f} {max(r['lateness_p99_us'] for r in rs):>7.0f} "
                  f"{max(r['lateness_max_us'] for r in rs):>8.0f}")
        total = sum(r["missed_periods"] for r in rows) / max(sum(r["periods"] for r in rows), 1)
        print(f"{N:>3}   all: {len(rows) // N} trials, missed {100 * total:.3f} % of the team's periods, worst p99 "
              f"{max(r['lateness_p99_us'] for r in rows):.0f} us; early ends: {early or 'none'}")


if __name__ == "__main__":
    main()
