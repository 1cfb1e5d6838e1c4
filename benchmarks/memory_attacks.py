"""Memory of the coordinator and the agents under the attacks of issue 23 (item 4).

Starts a coordinator and two agents of the paper's team over Zenoh on loopback (an
open team: anyone on the endpoint may put on its keys, as a member could on its own),
and from a session of its own, once trial 1 runs:

1. asks the coordinator's status with a 16 MiB payload, then with 48 MiB (a team
   status whose ``alive`` list has one byte per entry: it grows tenfold decoded);
2. puts a 24 MiB hello, in chunks, on each agent's hello key (its neighbour reads it);
3. puts 256 MiB of chunks that never finish on agent 1's five keys (state, hello,
   halted, report, status): 51 MiB each, every part but the last.

It prints each process's resident memory (VmRSS) before the attacks and after each,
with its peak so far (VmHWM), in MB. Run it against another tree of dilic with
``PYTHONPATH=<that tree's parent>`` (the processes inherit it).

    .venv/bin/python -m benchmarks.memory_attacks
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import msgpack
import zenoh

from dilic.agents.transport.ports import free_port
from dilic.protocol.messages import PROTOCOL_VERSION

MiB = 1 << 20
PART = 32 * 1024
NAME = "paper"


def rss(pid: int, field: str = "VmRSS") -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith(field + ":"):
            return int(line.split()[1]) / 1024
    return float("nan")


def parts(size: int, msg_id: int, finish: bool = True) -> list[bytes]:
    """A message of ``size`` bytes as chunks (``finish``: with its last part)."""
    count = -(-size // PART)
    head = {"v": PROTOCOL_VERSION, "kind": "chunk", "id": msg_id, "count": count}
    return [msgpack.packb({**head, "index": i, "data": b"\0" * PART}) for i in range(count if finish else count - 1)]


def hello(size: int) -> bytes:
    heard = list(range(1, size // 5))  # 5 bytes per id beyond 65535
    return msgpack.packb({"v": PROTOCOL_VERSION, "kind": "hello", "experiment": NAME, "agent": 1, "heard": heard})


def main() -> None:
    tmp = Path(tempfile.mkdtemp(prefix="dilic-mem-"))
    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    env = {**os.environ, "XDG_STATE_HOME": str(tmp / "state")}
    args = ["--iterations", "100", "--dt", "0.002", "--set", 'trial_length={kind="fixed"}']
    cmd = [sys.executable, "-m", "dilic.cli.main"]
    logs = {n: open(tmp / f"{n}.log", "w") for n in ("co", "agent1", "agent2")}
    procs = {"co": subprocess.Popen([*cmd, "coordinator", *args, "--listen", ep, "--out", str(tmp / "run")],
                                    stdout=logs["co"], stderr=subprocess.STDOUT, env=env, start_new_session=True)}
    for i in (1, 2):
        procs[f"agent{i}"] = subprocess.Popen(
            [*cmd, "agent", "--id", str(i), "--connect", ep, "--listen", f"tcp/127.0.0.1:{free_port()}",
             "--checkpoint", str(tmp / f"agent-{i}.npz")], stdout=logs[f"agent{i}"], stderr=subprocess.STDOUT,
            env=env, start_new_session=True)
    table: list[tuple[str, dict[str, float]]] = []
    try:
        deadline = time.monotonic() + 120
        while "trial 2: started" not in (tmp / "co.log").read_text():
            if time.monotonic() > deadline or any(p.poll() is not None for p in procs.values()):
                raise SystemExit("the team did not start:\n" + (tmp / "co.log").read_text())
            time.sleep(0.1)

        def measure(what: str, settle: float = 2.0) -> None:
            time.sleep(settle)  # what was sent is handled (and, for the peak, freed or not)
            table.append((what, {n: rss(p.pid) for n, p in procs.items()}))
            print(f"{what:48s}" + "".join(f"{v:7.0f} ({rss(p.pid, 'VmHWM'):5.0f})"
                                          for v, p in zip(table[-1][1].values(), procs.values())), flush=True)

        print(f"{'[MB resident (peak so far)]':48s}" + "".join(f"{n:>15s}" for n in procs), flush=True)
        measure("before the attacks")
        conf = zenoh.Config.from_json5(json.dumps({"mode": "peer", "connect": {"endpoints": [ep]},
                                                   "scouting": {"multicast": {"enabled": False}}}))
        with zenoh.open(conf) as session:
            time.sleep(1.0)
            for size in (16, 48):
                payload = msgpack.packb({"v": PROTOCOL_VERSION, "kind": "team_status", "experiment": NAME,
                                         "iteration": 1, "iterations": 1, "agents": [],
                                         "alive": [1] * (size * MiB)})
                replies = list(session.get(f"dilic/{NAME}/status", payload=payload, timeout=10.0))
                measure(f"status query of {size} MiB ({sum(1 for r in replies if r.ok)} answers)")
            for i in (1, 2):
                pub = session.declare_publisher(f"dilic/{NAME}/agent/{i}/hello",
                                                congestion_control=zenoh.CongestionControl.BLOCK)
                whole = hello(24 * MiB)
                count = -(-len(whole) // PART)
                for k in range(count):
                    pub.put(msgpack.packb({"v": PROTOCOL_VERSION, "kind": "chunk", "id": 200 + i, "index": k,
                                           "count": count, "data": whole[k * PART:(k + 1) * PART]}))
                pub.undeclare()
            measure("a 24 MiB hello to each agent")
            for n, kind in enumerate(("state", "hello", "halted", "report", "status")):
                pub = session.declare_publisher(f"dilic/{NAME}/agent/1/{kind}",
                                                congestion_control=zenoh.CongestionControl.BLOCK)
                for part in parts(256 * MiB // 5, 300 + n, finish=False):
                    pub.put(part)
                pub.undeclare()
            measure("256 MiB of unfinished chunks on agent 1's keys")
            measure("the same, 12 s later (past the chunk timeout)", settle=12.0)
        base = table[0][1]
        print(f"{'peak over the attacks, from before them':48s}"
              + "".join(f"{rss(p.pid, 'VmHWM') - base[n]:+15.0f}" for n, p in procs.items()))
        alive = {n: p.poll() is None for n, p in procs.items()}
        print("processes still running:", alive)
    finally:
        for p in procs.values():
            if p.poll() is None:
                os.killpg(p.pid, signal.SIGTERM)
        for p in procs.values():
            try:
                p.wait(timeout=10)
            except subprocess.TimeoutExpired:
                os.killpg(p.pid, signal.SIGKILL)
                p.wait()
        for f in logs.values():
            f.close()
        print("logs in", tmp)


if __name__ == "__main__":
    main()
