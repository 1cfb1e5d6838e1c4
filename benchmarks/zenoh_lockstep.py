"""Lock-steps per second over Zenoh against in-process, and the Zenoh round trip.

    .venv/bin/python benchmarks/zenoh_lockstep.py [--samples S] [--sizes 2 4 8 16] [--transports mesh lowlatency]
        [--paper] [--layouts mesh lowlatency router lockdown]

All in one run on this machine, so the figures compare as ratios:
  * ping-pong round trip between two processes over Zenoh (peer, ~100-byte
    payloads, express publishers; each side answers from its subscriber's
    callback, the receive path of dilic's agents), for each transport: TCP on
    loopback (mesh), and the low-latency transport over Unix sockets
    (lowlatency, `dilic run --lowlatency`): median and p99;
  * for each team size N (ring, agent 1 the only leader, the paper's arms) and
    transport: one trial of S samples with every agent its own process over
    Zenoh, against the same trial in-process; lock-steps (samples) per second;
  * with --paper: the paper's experiment (50 iterations) wall time in-process
    and over each transport, in the order A B C C B A.
The floor for one lock-step over Zenoh is half the round trip plus one agent's
compute for a sample (the in-process time per agent-step).
"""

from __future__ import annotations

import argparse
import json
import os
import queue
import threading
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from dilic.agents import config
from dilic.agents.services.node import CoordinatorNode
from dilic.agents.transport.ports import free_port
from dilic.agents.services.launch import local_team
from dilic.agents.services.simulate import simulate
from dilic.agents.transport.zenoh_bus import ZenohBus, session_config


ROOT = Path(__file__).parent.parent


PONG = r"""
import sys, zenoh, json
conf = zenoh.Config.from_json5(sys.argv[1])
with zenoh.open(conf) as s:
    pub = s.declare_publisher("bench/pong", congestion_control=zenoh.CongestionControl.BLOCK, express=True)
    sub = s.declare_subscriber("bench/ping", lambda sample: pub.put(sample.payload.to_bytes()))
    tok = s.liveliness().declare_token("bench/pong/alive")
    sys.stdin.read()
"""


def _pair(transport: str, tmp: str) -> tuple[dict, dict]:
    """Session configs (JSON) of the ping side (listens) and the pong side (connects)."""
    if transport == "mesh":
        ep, extra = f"tcp/127.0.0.1:{free_port()}", {}
    elif transport == "lowlatency":
        ep, extra = f"unixsock-stream/{tmp}/ping.sock", {
            "transport": {"unicast": {"lowlatency": True, "qos": {"enabled": False}}}}
    else:
        raise ValueError(f"unknown transport {transport!r}: mesh or lowlatency")
    base = {"mode": "peer", "scouting": {"multicast": {"enabled": False}}, **extra}
    return {**base, "listen": {"endpoints": [ep]}}, {**base, "connect": {"endpoints": [ep]}}


def ping_pong(n: int = 3000, transport: str = "mesh") -> tuple[float, float]:
    import zenoh

    with tempfile.TemporaryDirectory(prefix="dilic-pp-") as tmp:
        return _rally(n, *_pair(transport, tmp))


def _rally(n: int, ping_conf: dict, pong_conf: dict) -> tuple[float, float]:
    import zenoh

    with zenoh.open(zenoh.Config.from_json5(json.dumps(ping_conf))) as s:
        # a rally: each side answers from its subscriber's callback, as an agent's handler
        # publishes its next state from the callback that brought its neighbour's
        stamps: list[float] = []
        done = threading.Event()
        payload = bytes(100)
        pub = s.declare_publisher("bench/ping", congestion_control=zenoh.CongestionControl.BLOCK, express=True)

        def on_pong(sample) -> None:
            stamps.append(time.perf_counter())
            if len(stamps) < n + 201:
                pub.put(payload)
            else:
                done.set()

        sub = s.declare_subscriber("bench/pong", on_pong)
        alive = s.liveliness().declare_subscriber("bench/pong/alive", zenoh.handlers.FifoChannel(4), history=True)
        pong = subprocess.Popen([sys.executable, "-c", PONG, json.dumps(pong_conf)], stdin=subprocess.PIPE)
        try:
            alive.recv()
            deadline = time.monotonic() + 10
            while not pub.matching_status.matching and time.monotonic() < deadline:
                time.sleep(0.01)
            pub.put(payload)
            if not done.wait(60):
                raise RuntimeError("the ping-pong rally stalled")
        finally:
            pong.stdin.close()
            pong.wait(10)
        sub.undeclare()
        alive.undeclare()
    rtts = [b - a for a, b in zip(stamps[200:], stamps[201:])]  # after 200 of warm-up
    rtts.sort()
    return statistics.median(rtts), rtts[int(0.99 * len(rtts))]


def ping_pong_queue(n: int = 3000) -> tuple[float, float]:
    """The round trip as the previous sessions measured it: the ping side hands each
    pong to its main thread through a queue (one thread hand-over more than an agent)."""
    import zenoh

    ping_conf, pong_conf = _pair("mesh", "")
    with zenoh.open(zenoh.Config.from_json5(json.dumps(ping_conf))) as s:
        q: queue.SimpleQueue = queue.SimpleQueue()
        sub = s.declare_subscriber("bench/pong", lambda sample: q.put(sample.payload.to_bytes()))
        alive = s.liveliness().declare_subscriber("bench/pong/alive", zenoh.handlers.FifoChannel(4), history=True)
        pong = subprocess.Popen([sys.executable, "-c", PONG, json.dumps(pong_conf)], stdin=subprocess.PIPE)
        try:
            alive.recv()
            pub = s.declare_publisher("bench/ping", congestion_control=zenoh.CongestionControl.BLOCK)
            payload = bytes(100)
            deadline = time.monotonic() + 10
            while not pub.matching_status.matching and time.monotonic() < deadline:
                time.sleep(0.01)
            rtts = []
            for i in range(n + 200):
                t0 = time.perf_counter()
                pub.put(payload)
                q.get(timeout=5)
                if i >= 200:  # warm-up
                    rtts.append(time.perf_counter() - t0)
        finally:
            pong.stdin.close()
            pong.wait(10)
        sub.undeclare()
        alive.undeclare()
    rtts.sort()
    return statistics.median(rtts), rtts[int(0.99 * len(rtts))]


def team(N: int, samples: int, iterations: int = 2) -> config.Experiment:
    agents = ", ".join(f"{{id={i}, offset=[{0.1 * (i % 3)}, {0.1 * (i % 2)}]}}" for i in range(1, N + 1))
    edges = ", ".join(f"[{i}, {i % N + 1}]" for i in range(1, N + 1)) if N > 2 else "[1, 2]"
    T = samples * 0.001
    return config.load(None, [f"agents=[{agents}]", f"edges=[{edges}]", "leaders=[1]", f"T={T!r}",
                              'trial_length={kind="fixed"}', f"iterations={iterations}", f"name=bench{N}"])


def _wait_listening(port: int, timeout: float = 30.0) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        with socket.socket() as s:
            if s.connect_ex(("127.0.0.1", port)) == 0:
                return
        time.sleep(0.05)
    raise RuntimeError(f"nothing listens on port {port} after {timeout} s")


def _layout(exp: config.Experiment, layout: str, tmp: Path, helpers: list) -> tuple[object, list[list[str]]]:
    """The coordinator's session config and each agent's session options for ``layout``:
    mesh (peers), lowlatency (peers on the low-latency transport over Unix sockets,
    as `dilic run --lowlatency`), router (clients of `dilic router`), lockdown (clients of a
    `dilic lockdown` router: mutual TLS and the team's access-control list), tls
    (the same without the list)."""
    dilic = [sys.executable, "-m", "dilic.cli.main"]
    if layout in ("mesh", "lowlatency"):  # as dilic run (--lowlatency) opens them
        low = layout == "lowlatency"
        ep, conf, opts = local_team(exp, tmp if low else None)
        return session_config(zenoh_config=conf, listen=[ep], mode="peer", lowlatency=low), [
            opts[a.id] for a in exp.agents]
    port = free_port()
    if layout == "router":
        ep = f"tcp/127.0.0.1:{port}"
        helpers.append(subprocess.Popen([*dilic, "router", "--listen", ep], stdout=subprocess.DEVNULL))
        _wait_listening(port)
        return session_config(connect=[ep], mode="client"), [["--mode", "client", "--connect", ep] for _ in exp.agents]
    if layout in ("lockdown", "tls"):  # tls: the same without the access-control list
        names = ["router", "coordinator", "operator"] + [f"agent-{a.id}" for a in exp.agents]
        subprocess.run(["sh", str(ROOT / "deploy" / "secure" / "make-test-ca.sh"), str(tmp / "certs"), *names],
                       check=True, capture_output=True)
        (tmp / "exp.toml").write_text(exp.to_toml())
        subprocess.run([*dilic, "lockdown", str(tmp / "exp.toml"), "--certs", str(tmp / "certs"), "--out",
                        str(tmp / "lockdown"), "--endpoint", f"tls/localhost:{port}", "--listen",
                        f"tls/127.0.0.1:{port}"], check=True, capture_output=True)
        router = tmp / "lockdown" / "router.json5"
        if layout == "tls":
            conf = json.loads(router.read_text())
            conf["access_control"]["enabled"] = False
            router.write_text(json.dumps(conf))
        helpers.append(subprocess.Popen([*dilic, "router", "--zenoh-config", str(router)], stdout=subprocess.DEVNULL))
        _wait_listening(port)
        return session_config(zenoh_config=tmp / "lockdown" / "coordinator.json5"), [
            ["--zenoh-config", str(tmp / "lockdown" / f"agent-{a.id}.json5")] for a in exp.agents]
    raise ValueError(f"unknown layout {layout!r}: mesh, lowlatency, router, tls or lockdown")


def over_zenoh(exp: config.Experiment, layout: str = "mesh") -> list[float]:
    """Wall time of each trial, every agent its own process."""
    helpers: list[subprocess.Popen] = []
    procs = []
    with tempfile.TemporaryDirectory() as tmp:
        conf, agent_opts = _layout(exp, layout, Path(tmp), helpers)
        bus = ZenohBus(conf, open_timeout=10)
        try:
            node = CoordinatorNode(experiment=exp, bus=bus, out=None)
            for a, opts in zip(exp.agents, agent_opts):
                procs.append(subprocess.Popen(
                    [sys.executable, "-m", "dilic.cli.main", "agent", "--id", str(a.id), "--experiment", exp.name,
                     *opts, "--checkpoint", str(Path(tmp) / f"agent-{a.id}.npz")],
                    stdin=subprocess.DEVNULL))
            marks = []
            orig_start = node.co.start

            def start(k, pace=None):
                marks.append(time.perf_counter())
                return orig_start(k, pace)

            node.co.start = start
            ends = []
            node.run(join_timeout=120, on_trial=lambda r, rows: ends.append(time.perf_counter()))
            return [e - s for s, e in zip(marks, ends)]
        finally:
            bus.close()
            reap(procs)
            for h in helpers:
                h.terminate()
                h.wait(10)


def reap(procs: list[subprocess.Popen], grace: float = 10.0) -> None:
    """Wait for the agent processes (they leave at the experiment's end); kill what stays."""
    for p in procs:
        try:
            p.wait(grace)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()


def in_process(exp: config.Experiment) -> list[float]:
    # the services engine: the same agent code as over Zenoh, on the in-memory bus (the
    # team engine would compare the transport with a different driver)
    marks = [time.perf_counter()]
    simulate(experiment=exp, engine="services", on_trial=lambda r, rows: marks.append(time.perf_counter()))
    return [b - a for a, b in zip(marks, marks[1:])]


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--samples", type=int, default=3000, help="samples per trial")
    ap.add_argument("--sizes", type=int, nargs="+", default=[2, 4, 8, 16])
    ap.add_argument("--transports", nargs="+", default=["mesh", "lowlatency"],
                    help="transports to compare: mesh (TCP on loopback), lowlatency (Unix sockets)")
    ap.add_argument("--delivery", nargs="+", default=["direct"], help="bus delivery modes to compare: direct queue")
    ap.add_argument("--paper", action="store_true", help="also the paper's experiment, 50 iterations, every way")
    ap.add_argument("--layouts", nargs="+", default=[],
                    help="also compare session layouts at N = 2 (direct delivery): mesh lowlatency router tls lockdown")
    args = ap.parse_args()
    rtt = {}
    for transport in args.transports:
        med, p99 = rtt[transport] = ping_pong(transport=transport)
        print(f"zenoh ping-pong round trip, {transport}, answered from the callbacks (the agents' path): median "
              f"{med * 1e6:.0f} us, p99 {p99 * 1e6:.0f} us (one way ~ {med * 5e5:.0f} us)")
    if "queue" in args.delivery:
        qmed, qp99 = ping_pong_queue()
        print(f"  mesh, through a queue to the main thread: median {qmed * 1e6:.0f} us, p99 {qp99 * 1e6:.0f} us")
    print(f"{'N':>3} {'transport':>10} {'delivery':>8} {'in-process steps/s':>19} {'zenoh steps/s':>14} {'ratio':>6} "
          f"{'us/step zenoh':>14} {'floor us':>9} {'x floor':>8}")
    for N in args.sizes:
        exp = team(N, args.samples)
        t_in = in_process(exp)[-1]  # the second trial: no start-up in it
        S = exp.samples
        per_agent_step = t_in / (S * N)
        for transport in args.transports:
            floor = rtt[transport][0] / 2 + per_agent_step  # over this transport's own round trip
            for delivery in args.delivery:
                os.environ["DILIC_DELIVERY"] = delivery  # the agent processes inherit it
                t_z = over_zenoh(exp, transport)[-1]
                print(f"{N:>3} {transport:>10} {delivery:>8} {S / t_in:>19.0f} {S / t_z:>14.0f} {t_z / t_in:>6.2f} "
                      f"{t_z / S * 1e6:>14.1f} {floor * 1e6:>9.1f} {t_z / S / floor:>8.2f}")
    if args.layouts:
        exp = team(2, args.samples)
        t_in = in_process(exp)[-1]
        S = exp.samples
        os.environ["DILIC_DELIVERY"] = "direct"
        print(f"N = 2 by session layout (in-process {t_in / S * 1e6:.1f} us per lock-step):")
        base = None
        for layout in args.layouts:
            t_z = over_zenoh(exp, layout)[-1]
            base = base or t_z
            print(f"  {layout:>9}: {t_z / S * 1e6:7.1f} us per lock-step, {t_z / base:.2f}x the first layout")
    if args.paper:
        # In the order in-process, then each transport, then back (A B C C B A): this
        # machine's speed drifts by up to 2x over minutes, and the order cancels a steady drift.
        exp = config.Experiment()
        ways = ["in-process", *args.transports]
        times: dict[str, list[float]] = {w: [] for w in ways}
        for way in ways + ways[::-1]:
            t0 = time.perf_counter()
            in_process(exp) if way == "in-process" else over_zenoh(exp, way)
            times[way].append(time.perf_counter() - t0)
        t_in = sum(times["in-process"])
        print(f"paper experiment (50 iterations), {' '.join(ways + ways[::-1])}: in-process "
              f"{' + '.join(f'{t:.1f}' for t in times['in-process'])} s")
        for way in args.transports:
            print(f"  over zenoh, {way}: {' + '.join(f'{t:.1f}' for t in times[way])} s, ratio "
                  f"{sum(times[way]) / t_in:.2f}")


if __name__ == "__main__":
    main()
