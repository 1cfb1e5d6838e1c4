"""Test hosts in Linux network namespaces joined by veth pairs through a bridge.

Every host gets its own namespace with one interface on 10.199.<net>.0/24; the
bridge lives in a namespace of its own. Needs root and iproute2; the traffic
never leaves the namespaces this module creates.
"""

from __future__ import annotations

import os
import shutil
import subprocess


def _ip(*args: str) -> None:
    subprocess.run(["ip", *args], check=True, capture_output=True, text=True, timeout=10)


def why_not() -> str | None:
    """Why namespaces cannot be made here, or None."""
    if shutil.which("ip") is None:
        return "iproute2 (ip) is not installed"
    if os.geteuid() != 0:
        return "network namespaces need root"
    probe = f"dlprobe{os.getpid()}"
    try:
        _ip("netns", "add", probe)
    except subprocess.CalledProcessError as err:
        return f"cannot create a network namespace: {err.stderr.strip()}"
    _ip("netns", "del", probe)
    return None


def why_not_levers(levers: list[str]) -> str | None:
    """Why a benchmark of ``levers`` cannot run here (namespaces, or nft for the "nft" lever), or None."""
    problem = why_not()
    if problem:
        return f"cannot run: {problem}"
    if "nft" in levers and shutil.which("nft") is None:
        return "cannot run the nft lever: nftables is not installed (apt-get install nftables)"
    return None


class Hosts:
    """``Hosts(["c", "a1"])``: namespaces with addresses 10.199.N.1, .2, ... in that order."""

    def __init__(self, names: list[str], net: int = 7) -> None:
        tag = f"{os.getpid() % 10000}"
        self.ns = {n: f"dl{tag}{n}" for n in names}
        self.addr = {n: f"10.199.{net}.{i + 1}" for i, n in enumerate(names)}
        self.switch = f"dl{tag}sw"
        self._made: list[str] = []
        try:
            self._make(names)
        except BaseException:
            self.close()
            raise

    def _make(self, names: list[str]) -> None:
        _ip("netns", "add", self.switch)
        self._made.append(self.switch)
        sw = ["-n", self.switch]
        _ip(*sw, "link", "add", "br0", "type", "bridge")
        _ip(*sw, "link", "set", "br0", "up")
        for i, n in enumerate(names):
            ns = self.ns[n]
            _ip("netns", "add", ns)
            self._made.append(ns)
            peer = f"p{i}"
            _ip("-n", ns, "link", "add", "eth0", "type", "veth", "peer", "name", peer, "netns", self.switch)
            _ip(*sw, "link", "set", peer, "master", "br0")
            _ip(*sw, "link", "set", peer, "up")
            _ip("-n", ns, "addr", "add", f"{self.addr[n]}/24", "dev", "eth0")
            _ip("-n", ns, "link", "set", "eth0", "up")
            _ip("-n", ns, "link", "set", "lo", "up")

    def prefix(self, host: str) -> list[str]:
        """Command prefix that runs a program on ``host``."""
        return ["ip", "netns", "exec", self.ns[host]]

    def close(self) -> None:
        for ns in reversed(self._made):
            subprocess.run(["ip", "netns", "pids", ns], capture_output=True)
            subprocess.run(["ip", "netns", "del", ns], capture_output=True)
        self._made.clear()


# Run with `python -c` on a host: a stranger's flood of failed TLS handshakes (RATE a second
# for SECONDS: connect, the first bytes of a ClientHello, close; prints how many), and a
# member's session opened and closed (prints the seconds it took, or "fail SECONDS ERROR").
FLOOD = """
import socket, sys, time
host, port, rate, seconds = sys.argv[1], int(sys.argv[2]), float(sys.argv[3]), float(sys.argv[4])
n, t0 = 0, time.monotonic()
while time.monotonic() - t0 < seconds:
    try:
        s = socket.create_connection((host, port), timeout=1)
        s.sendall(b"\\x16\\x03\\x01\\x02\\x00\\x01")
        s.close()
        n += 1
    except OSError:
        pass
    time.sleep(max(0.0, t0 + n / rate - time.monotonic()))
print(n)
"""
OPEN = """
import sys, time, zenoh
t0 = time.monotonic()
try:
    s = zenoh.open(zenoh.Config.from_file(sys.argv[1]))
    s.close()
    print(f"{time.monotonic() - t0:.3f}")
except Exception as err:
    print(f"fail {time.monotonic() - t0:.3f} {type(err).__name__}")
"""
# Sessions held open (run with `python -c`, on a host or not): CONFIG N opens N sessions,
# prints how many opened and how many failed, and holds them until its stdin closes.
HOLD = """
import sys, zenoh
conf, n = zenoh.Config.from_file(sys.argv[1]), int(sys.argv[2])
held, failed = [], 0
for _ in range(n):
    try:
        held.append(zenoh.open(conf))
    except Exception:
        failed += 1
print(len(held), failed, flush=True)
sys.stdin.read()
"""
# The firewall rule of docs/reliability.md, in nft's words: on the router's host, new
# connections to its port past 2 a second (a burst of 4) from one source address are dropped.
NFT_RULES = ["add table inet dilic", "add chain inet dilic input {{ type filter hook input priority 0; }}",
             "add rule inet dilic input tcp dport {port} ct state new "
             "meter strangers {{ ip saddr limit rate over 2/second burst 4 packets }} drop"]
# The second rule of docs/reliability.md: at most {most} connections open at once to the
# router's port from one source address (each session is one), the rest refused at once.
NFT_SESSION_RULES = ["add table inet dilic", "add chain inet dilic input {{ type filter hook input priority 0; }}",
                     "add set inet dilic sessions {{ type ipv4_addr; size 65535; flags dynamic; }}",
                     "add rule inet dilic input tcp dport {port} ct state new "
                     "add @sessions {{ ip saddr ct count over {most} }} reject with tcp reset"]
