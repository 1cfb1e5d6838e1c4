"""A stranger's flood of failed TLS handshakes against a locked-down router (issue 23 item 1).

    sudo .venv/bin/python benchmarks/handshake_flood.py [--rate 15] [--seconds 20] [--levers none,port,nft]

Three network namespaces on a bridge: the router's host, a stranger's, a member's.
The stranger opens RATE connections a second to the router's TLS port, sends the
first bytes of a ClientHello and closes. Meanwhile the member opens a session
(the operator's credential) once a second and closes it: how long each open took,
or that it failed, before, during and after the flood. Per lever, in one run:

- none: the router as `dilic lockdown` writes it;
- port: the router also listens on a second port; the flood goes to the first,
  the member to the second (each listener has its own accept loop);
- nft: the router's host drops new connections past 2 a second (burst 4) per
  source address (the rule in docs/reliability.md).

Needs root, iproute2, and nftables for the last lever. Prints one line per
member attempt and a summary per lever; the figures go to docs/reliability.md.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from tests.conftest import make_test_ca  # noqa: E402
from tests.netns import FLOOD, NFT_RULES, OPEN, Hosts, why_not_levers  # noqa: E402

PORT, SECOND = 7447, 7448


def run_lever(lever: str, hosts: Hosts, work: Path, rate: float, seconds: float) -> dict:
    r_addr = hosts.addr["router"]
    certs = work / "certs"
    conf_dir = work / f"lockdown-{lever}"
    subprocess.run([sys.executable, "-m", "dilic.cli.main", "lockdown", "--certs", str(certs), "--out", str(conf_dir),
                    "--endpoint", f"tls/{r_addr}:{PORT}"], check=True, capture_output=True)
    router_conf = json.loads((conf_dir / "router.json5").read_text())
    member_conf = json.loads((conf_dir / "operator.json5").read_text())
    if lever == "port":
        router_conf["listen"]["endpoints"].append(f"tls/{r_addr}:{SECOND}")
        member_conf["connect"]["endpoints"] = [f"tls/{r_addr}:{SECOND}"]
    (conf_dir / "router.json5").write_text(json.dumps(router_conf))
    (conf_dir / "member.json5").write_text(json.dumps(member_conf))
    ns = hosts.ns["router"]
    if lever == "nft":
        for cmd in NFT_RULES:
            subprocess.run(["ip", "netns", "exec", ns, "nft", cmd.format(port=PORT)], check=True)
    log = open(work / f"router-{lever}.log", "w")
    router = subprocess.Popen([*hosts.prefix("router"), sys.executable, "-m", "dilic.cli.main", "router",
                               "--zenoh-config", str(conf_dir / "router.json5")], stdout=log, stderr=subprocess.STDOUT,
                              cwd=ROOT)
    rows = []
    try:
        deadline = time.monotonic() + 30
        while "router listening" not in (work / f"router-{lever}.log").read_text():
            if time.monotonic() > deadline:
                raise RuntimeError("the router did not start")
            time.sleep(0.1)

        def attempt(phase: str) -> None:
            out = subprocess.run([*hosts.prefix("member"), sys.executable, "-c", OPEN, str(conf_dir / "member.json5")],
                                 capture_output=True, text=True, timeout=60).stdout.strip()
            rows.append((phase, out))
            print(f"  {lever:5s} {phase:7s} {out}", flush=True)

        for _ in range(3):
            attempt("before")
            time.sleep(0.5)
        flood = subprocess.Popen([*hosts.prefix("stranger"), sys.executable, "-c", FLOOD, r_addr, str(PORT), str(rate),
                                  str(seconds)], stdout=subprocess.PIPE, text=True)
        t0 = time.monotonic()
        while time.monotonic() - t0 < seconds:
            attempt("during")
            time.sleep(0.5)
        sent = int(flood.communicate(timeout=60)[0].strip() or 0)
        t1 = time.monotonic()
        while time.monotonic() - t1 < 12:
            attempt(f"+{time.monotonic() - t1:.0f}s")
            time.sleep(0.5)
    finally:
        router.terminate()
        router.wait(timeout=10)
        if lever == "nft":
            subprocess.run(["ip", "netns", "exec", ns, "nft", "delete", "table", "inet", "dilic"])
    return {"sent": sent, "rows": rows}


def summary(rows: list[tuple[str, str]], phase) -> str:
    chosen = [out for p, out in rows if phase(p)]
    ok = [float(o) for o in chosen if not o.startswith("fail")]
    fails = len(chosen) - len(ok)
    med = f"median {statistics.median(ok):.2f} s, max {max(ok):.2f} s" if ok else "none opened"
    return f"{len(ok)}/{len(chosen)} opened ({med}), {fails} failed"


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--rate", type=float, default=15.0)
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument("--levers", default="none,port,nft")
    args = ap.parse_args()
    levers = args.levers.split(",")
    problem = why_not_levers(levers)
    if problem:
        sys.exit(problem)
    work = Path(tempfile.mkdtemp(prefix="dilic-flood-"))
    hosts = Hosts(["router", "stranger", "member"], net=9)
    try:
        make_test_ca(work / "certs", "router", "coordinator", "operator", "agent-1", "agent-2",
                     hosts=hosts.addr["router"])
        results = {lever: run_lever(lever, hosts, work, args.rate, args.seconds) for lever in levers}
    finally:
        hosts.close()
    print(f"\nflood: {args.rate:g} connections/s for {args.seconds:g} s (first bytes of a ClientHello, then close)")
    for lever, res in results.items():
        rows = res["rows"]
        print(f"{lever:5s} sent {res['sent']:4d} | before: {summary(rows, lambda p: p == 'before')} | "
              f"during: {summary(rows, lambda p: p == 'during')} | after: "
              f"{summary(rows, lambda p: p.startswith('+'))}")
        late = [p for p, o in rows if p.startswith("+") and o.startswith("fail")]
        if late:
            print(f"      after the flood, failures until {late[-1]}")


if __name__ == "__main__":
    main()
