"""A locked-down team at work while a stranger floods the router (issue 23 item 1).

    sudo .venv/bin/python benchmarks/flood_team.py [--rate 50] [--levers quiet,none,nft]

Network namespaces on a bridge: the router's host, the coordinator's, one per
agent, an operator's and a stranger's, each with its own address. The paper's
team runs locked down (`dilic lockdown`, mutual TLS). Per lever, in one run:

- quiet: no flood (the baseline of every figure below);
- none: the stranger floods the router's TLS port (RATE connections a second:
  the first bytes of a ClientHello, then close) from the start of trial 2 to
  the end of the run; the router as `dilic lockdown` writes it;
- nft: the same flood, with docs/reliability.md's two rules on the router's host.

Each lever runs the team twice:

1. untouched: 3 trials under the flood; is metrics.csv `dilic simulate`'s, byte for byte?
2. disturbed: 6 trials; during trial 2 agent 2 is killed (SIGKILL) and started
   again: the seconds from its start to the coordinator's `agent 2: joined`.
   Once trial 4 runs, the coordinator is killed and started again with
   `--resume`: the seconds until both agents have joined it. During trial 5 the
   operator runs `dilic stop`: the seconds the command took, and the seconds from
   its start until the coordinator logged the stop.

Each time includes a Python process's start (about 1 s here): compare a lever's
figures with quiet's, measured in the same run. A step not done within 30 s is
reported so; the flood then ends until the team has recovered, and the next
step starts it again. Needs root, iproute2 and nftables.
"""

from __future__ import annotations

import argparse
import os
import re
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from tests.conftest import make_test_ca, simulated_metrics  # noqa: E402
from tests.netns import FLOOD, NFT_RULES, NFT_SESSION_RULES, Hosts, why_not_levers  # noqa: E402

PORT = 7447
WITHIN = 30.0  # s: a measured step that takes longer is reported as not done
RECOVERY = 300.0  # s after the flood ended: a step not done by then ends the lever's run


class GaveUp(Exception):
    pass

DILIC = [sys.executable, "-m", "dilic.cli.main"]
HOSTS = ["router", "coord", "a1", "a2", "op", "stranger"]


class Team:
    def __init__(self, hosts: Hosts, conf: Path, work: Path) -> None:
        self.hosts, self.conf, self.work = hosts, conf, work
        self.procs: list[subprocess.Popen] = []

    def start(self, host: str, name: str, *args: str) -> tuple[subprocess.Popen, Path]:
        log = self.work / f"{name}-{len(self.procs)}.log"
        with open(log, "w") as f:
            p = subprocess.Popen([*self.hosts.prefix(host), *DILIC, *args], stdout=f, stderr=subprocess.STDOUT,
                                 stdin=subprocess.DEVNULL, cwd=ROOT, start_new_session=True,
                                 env={**os.environ, "COLUMNS": "200", "XDG_STATE_HOME": str(self.work / "state")})
        self.procs.append(p)
        return p, log

    def coordinator(self, *args: str) -> tuple[subprocess.Popen, Path]:
        return self.start("coord", "coordinator", "coordinator", *args, "--zenoh-config",
                          str(self.conf / "coordinator.json5"), "--verbose")

    def agent(self, i: int, run: str) -> tuple[subprocess.Popen, Path]:
        return self.start(f"a{i}", f"agent{i}", "agent", "--id", str(i), "--zenoh-config",
                          str(self.conf / f"agent-{i}.json5"), "--checkpoint", str(self.work / f"{run}-agent-{i}.npz"))

    def close(self) -> None:
        for p in self.procs:
            if p.poll() is None:
                os.killpg(p.pid, signal.SIGKILL)
                p.wait()


def wait_for(log: Path, pattern: str, timeout: float, count: int = 1) -> float:
    """Seconds (monotonic) at which ``log`` holds ``pattern`` ``count`` times."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if len(re.findall(pattern, log.read_text())) >= count:
            return time.monotonic()
        time.sleep(0.02)
    raise RuntimeError(f"{log.name}: no {pattern!r} x{count} within {timeout} s:\n{log.read_text()[-2000:]}")


def run_lever(lever: str, hosts: Hosts, work: Path, rate: float, sim: str) -> dict:
    router_addr = hosts.addr["router"]
    conf = work / f"lockdown-{lever}"
    subprocess.run([*DILIC, "lockdown", "--certs", str(work / "certs"), "--out", str(conf), "--endpoint",
                    f"tls/{router_addr}:{PORT}"], check=True, capture_output=True, cwd=ROOT)
    if lever == "nft":
        for rule in NFT_RULES + NFT_SESSION_RULES[2:]:
            subprocess.run([*hosts.prefix("router"), "nft", rule.format(port=PORT, most=16)], check=True)
    team = Team(hosts, conf, work / lever)
    team.work.mkdir()
    floods: list[subprocess.Popen] = []

    def flood(on: bool = True) -> None:
        """The stranger's flood on (if it is not already, and the lever has one) or off."""
        if on and lever != "quiet" and not floods:
            floods.append(subprocess.Popen([*hosts.prefix("stranger"), sys.executable, "-c", FLOOD, router_addr,
                                            str(PORT), str(rate), "600"], stdout=subprocess.PIPE, text=True))
            time.sleep(1.0)  # under way
        elif not on:
            for f in floods:
                f.kill()
                f.wait()
            floods.clear()

    def measured(what: str, t0: float, log: Path, *patterns: str, count: int = 1) -> None:
        """The seconds from t0 until each pattern is in the log (the last), or None past WITHIN
        s; then the flood ends until the team has recovered (the next step starts it again)."""
        try:
            res[what] = max(wait_for(log, pat, WITHIN, count) for pat in patterns) - t0
        except RuntimeError:
            res[what] = None
            flood(False)
            t1 = time.monotonic()
            try:
                for pat in patterns:
                    wait_for(log, pat, RECOVERY, count)
            except RuntimeError:
                raise GaveUp(f"{what}: not done within {WITHIN:g} s of the flood, nor {RECOVERY:g} s after it "
                             "ended") from None
            res[what + " after the flood"] = time.monotonic() - t1

    res: dict = {}
    try:
        _, rlog = team.start("router", "router", "router", "--zenoh-config", str(conf / "router.json5"))
        wait_for(rlog, "router listening", 30)
        # 1. untouched
        co, clog = team.coordinator("--out", str(team.work / "untouched"), "--iterations", "3")
        for i in (1, 2):
            team.agent(i, "untouched")
        wait_for(clog, r"trial 2: started", 120)
        flood()
        co.wait(timeout=300)
        res["untouched"] = (team.work / "untouched" / "metrics.csv").read_text() == sim
        flood(False)
        time.sleep(12)  # the flood's after-effects and the agents' leases end (10 s)
        for p in team.procs[1:]:
            if p.poll() is None:
                os.killpg(p.pid, signal.SIGKILL)
                p.wait()
        # 2. disturbed
        out = team.work / "disturbed"
        co, clog = team.coordinator("--out", str(out), "--iterations", "6")
        agents = {i: team.agent(i, "disturbed") for i in (1, 2)}
        wait_for(clog, r"trial 2: started", 120)
        flood()
        os.killpg(agents[2][0].pid, signal.SIGKILL)
        agents[2][0].wait()
        wait_for(clog, r"agent 2: (gone|left)", 60)
        t0 = time.monotonic()
        agents[2] = team.agent(2, "disturbed")
        measured("agent restart", t0, clog, r"agent 2: joined", count=2)
        wait_for(clog, r"trial 4: started", 300)
        flood()
        os.killpg(co.pid, signal.SIGKILL)
        co.wait()
        t0 = time.monotonic()
        co, clog = team.coordinator("--resume", str(out))
        measured("coordinator resume", t0, clog, r"agent 1: joined", r"agent 2: joined")
        wait_for(clog, r"trial 5: started", 300)
        flood()
        t0 = time.monotonic()
        stop = subprocess.run([*hosts.prefix("op"), *DILIC, "stop", "--zenoh-config", str(conf / "operator.json5")],
                              capture_output=True, text=True, timeout=120, cwd=ROOT)
        res["stop command"], res["stop rc"] = time.monotonic() - t0, stop.returncode
        measured("stop logged", t0, clog, r"trial 5/\d+: stopped")
        co.wait(timeout=300)
    except GaveUp as why:
        res["gave up"] = str(why)
    except (RuntimeError, subprocess.TimeoutExpired) as why:  # a step that is not measured timed out
        res["gave up"] = str(why).splitlines()[0]
    finally:
        for f in floods:
            f.kill()
            f.wait()
        team.close()
        if lever == "nft":
            subprocess.run([*hosts.prefix("router"), "nft", "delete", "table", "inet", "dilic"])
    return res


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rate", type=float, default=50.0)
    ap.add_argument("--levers", default="quiet,none,nft")
    args = ap.parse_args()
    levers = args.levers.split(",")
    problem = why_not_levers(levers)
    if problem:
        sys.exit(problem)
    work = Path(tempfile.mkdtemp(prefix="dilic-flood-team-"))
    sim = simulated_metrics(["--iterations", "3"], work / "sim")
    hosts = Hosts(HOSTS, net=10)
    try:
        make_test_ca(work / "certs", "router", "coordinator", "operator", "agent-1", "agent-2",
                     hosts=hosts.addr["router"])
        results = {}
        for lever in levers:
            results[lever] = run_lever(lever, hosts, work, args.rate, sim)
            print(lever, results[lever], flush=True)
    finally:
        hosts.close()
    print(f"\nflood: {args.rate:g} connections/s from trial 2 on (quiet: none); seconds, Python start included")
    print("| lever | untouched run = simulate | agent 2 restarted -> joined | coordinator --resume -> both joined "
          "| dilic stop: command | dilic stop: start -> logged |")
    print("|---|---|---|---|---|---|")
    def secs(x) -> str:
        return f"not within {WITHIN:g}" if x is None else f"{x:.2f}"

    for lever, r in results.items():
        def cell(what: str) -> str:
            if what not in r:
                return "not reached"
            after = r.get(what + " after the flood")
            return secs(r[what]) + ("" if after is None else f" (then {after:.1f} s after the flood ended)")

        stop = f"{r['stop command']:.2f} (rc {r['stop rc']})" if "stop command" in r else "not reached"
        print(f"| {lever} | {'yes' if r.get('untouched') else 'NO'} | {cell('agent restart')} | "
              f"{cell('coordinator resume')} | {stop} | {cell('stop logged')} |")
        if "gave up" in r:
            print(f"  {lever}: gave up: {r['gave up']}")


if __name__ == "__main__":
    main()
