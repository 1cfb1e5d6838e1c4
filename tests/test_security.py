"""A locked-down team (`dilic lockdown`): outsiders cannot join, read or write,
and members write only their own keys, while the team runs to the same numbers."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from dilic.protocol import keys

from .conftest import cli_overrides, experiment, make_test_ca, simulated_metrics
from .procs import free_port, free_ports, wait_until

pytestmark = [
    pytest.mark.integration,
    pytest.mark.skipif(shutil.which("openssl") is None, reason="openssl is needed to make the test certificates"),
]

TEAM = ["router", "coordinator", "operator", "agent-1", "agent-2"]


def lockdown(procs, tmp_path, *args: str) -> Path:
    out = tmp_path / "lockdown"
    p = procs.start("lockdown", "--out", str(out), *args, name="lockdown")
    assert procs.wait(p, 60) == 0, procs.log(p)
    return out


def client(conf_dir: Path, name: str, tmp_path: Path, edit) -> Path:
    """A copy of ``name``.json5 changed by ``edit(dict)``: the credentials an intruder tries."""
    conf = json.loads((conf_dir / f"{name}.json5").read_text())
    edit(conf)
    path = tmp_path / f"intruder-{len(list(tmp_path.glob('intruder-*')))}.json5"
    path.write_text(json.dumps(conf))
    return path


def intruders(confs: list[Path], tmp_path: Path) -> list[tuple[subprocess.Popen, Path]]:
    """Start the intruders; returns once each is ready (subscribed) or has failed to open."""
    tries = []
    for n, c in enumerate(confs):
        out = tmp_path / f"tried-{n}.out"
        with open(out, "w") as f:
            p = subprocess.Popen([sys.executable, str(Path(__file__).parent / "intruder.py"), str(c), "paper"],
                                 stdin=subprocess.PIPE, stdout=f, text=True)
        tries.append((p, out))
    for p, out in tries:
        wait_until(lambda: out.read_text().endswith("\n") or p.poll() is not None, 60, f"intruder {out.name}")
    return tries


def outcome(p: subprocess.Popen, out: Path) -> dict:
    try:
        p.stdin.close()  # it reports and exits
        p.wait(timeout=30)
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
    return json.loads(out.read_text().splitlines()[-1])


def run_team(procs, tmp_path, conf_dir: Path, args: list[str], confs: list[Path],
             twin: int | None = None) -> list[dict]:
    """The router, the intruders (trying from before the team joins until it is done),
    then the coordinator and agents of ``conf_dir``. ``twin``: the index of an intruder
    holding a member's credential; it keeps the team from starting (two sessions of one
    member), so it leaves once the coordinator has said so and both agents have joined."""
    r = procs.start("router", "--zenoh-config", str(conf_dir / "router.json5"), name="router")
    wait_until(lambda: "router listening" in procs.log(r), 30, "the router to listen")
    tries = intruders(confs, tmp_path)
    results: dict[int, dict] = {}
    try:
        co = procs.start("coordinator", *args, "--zenoh-config", str(conf_dir / "coordinator.json5"),
                         "--out", str(tmp_path / "run"), "--verbose", name="co")
        for i in (1, 2):
            procs.start("agent", "--id", str(i), "--zenoh-config", str(conf_dir / f"agent-{i}.json5"),
                        "--checkpoint", str(tmp_path / f"agent-{i}.npz"), name=f"agent{i}")
        if twin is not None:
            wait_until(lambda: "held by 2 sessions" in procs.log(co) and "agent 1: joined" in procs.log(co)
                       and "agent 2: joined" in procs.log(co), 120, "the team to join beside the twin")
            assert "started" not in procs.log(co)
            results[twin] = outcome(*tries[twin])
        assert procs.wait(co, 240) == 0, procs.log(co)
    finally:
        results.update({n: outcome(p, out) for n, (p, out) in enumerate(tries) if n not in results})
    results = [results[n] for n in range(len(tries))]
    assert (tmp_path / "run" / "metrics.csv").read_text() == simulated_metrics(args, tmp_path / "sim")
    return results


def test_mutual_tls_and_the_acl_keep_out_whoever_is_not_the_team(procs, tmp_path):
    certs, other = tmp_path / "certs", tmp_path / "other-ca"
    make_test_ca(certs, *TEAM, "agent-3")  # agent-3: a certificate of this CA, but no member of the team
    make_test_ca(other, "agent-1")  # someone else's CA, claiming to be agent 1
    port = free_port()
    conf_dir = lockdown(procs, tmp_path, "--certs", str(certs), "--endpoint", f"tls/localhost:{port}",
                        "--listen", f"tls/127.0.0.1:{port}")
    tls = ("transport", "link", "tls")

    def set_tls(**kw):
        def edit(conf):
            t = conf
            for k in tls:
                t = t[k]
            for k, v in kw.items():
                if v is None:
                    t.pop(k, None)
                else:
                    t[k] = v
        return edit

    confs = [
        client(conf_dir, "agent-1", tmp_path, set_tls(connect_certificate=None, connect_private_key=None)),
        client(conf_dir, "agent-1", tmp_path, set_tls(connect_certificate=str(other / "agent-1.pem"),
                                                      connect_private_key=str(other / "agent-1.key"))),
        client(conf_dir, "agent-1", tmp_path, set_tls(connect_certificate=str(certs / "agent-3.pem"),
                                                      connect_private_key=str(certs / "agent-3.key"))),
        conf_dir / "operator.json5",
        conf_dir / "agent-2.json5",  # a member, trying to write agent 1's keys and read its slice
    ]
    # the member's is a second session of agent 2: no trial starts until it has left; the states
    # it forged for trial 1 would be agent 2's first ones (kept between trials) had they got through
    no_cert, other_ca, no_role, operator, member = run_team(
        procs, tmp_path, conf_dir, ["--iterations", "2", "--dt", "0.002"], confs, twin=4)
    assert not no_cert["opened"] and not other_ca["opened"]
    assert no_role["opened"] and no_role["sent"] > 0 and no_role["received"] == {}
    # the operator may only ask the coordinator: the team's status, nothing else
    assert set(operator["received"]) == {"reply:dilic/paper/status"}
    # and the team's map is not its to see: no listener anywhere, only the two queryables it may ask
    assert operator["listeners"] == [] and operator["servers"] == ["dilic/paper/control/stop", "dilic/paper/status"]
    # a member learns who listens on its own keys (agent 1 on its state: the positive control; the
    # coordinator's subscriptions to every agent's halts, reports and statuses) and who serves the
    # slices, but not who listens to anyone else: the neighbour map stays the router's
    assert "dilic/paper/agent/2/state" in member["listeners"]
    assert not [k for k in member["listeners"] if k.endswith(("/state", "/hello")) and "/agent/2/" not in k]
    assert member["servers"] and set(member["servers"]) <= {f"dilic/paper/agent/{i}/config" for i in (1, 2, 3)}
    assert no_role["listeners"] == [] and no_role["servers"] == []
    # agent 2 reads what agent 2 may read (agent 1's hellos: the positive control) and nothing else
    assert member["received"].get("dilic/paper/agent/1/hello", 0) > 0
    allowed = {f"dilic/paper/{k}" for k in ("agent/1/state", "agent/1/hello", "trial/start", "trial/stop",
                                             "control/end", "alive/agent/1", "alive/coordinator")}
    assert set(member["received"]) <= allowed
    # every forged state, stop and end was dropped by the router: metrics.csv is a clean run's (run_team)


def test_user_password_keeps_out_wrong_and_missing_credentials(procs, tmp_path):
    port = free_port()
    conf_dir = lockdown(procs, tmp_path, "--auth", "password", "--endpoint", f"tcp/127.0.0.1:{port}",
                        "--insecure-transport")
    assert "anyone on the path can read and change" in procs.log(next(p for p, _ in procs.procs))
    assert oct((conf_dir / "credentials.txt").stat().st_mode & 0o777) == "0o600"

    def auth(user=None, password=None, drop=False):
        def edit(conf):
            if drop:
                conf.pop("transport")
            else:
                conf["transport"]["auth"]["usrpwd"].update(
                    {k: v for k, v in (("user", user), ("password", password)) if v is not None})
        return edit

    confs = [
        client(conf_dir, "agent-1", tmp_path, auth(drop=True)),
        client(conf_dir, "agent-1", tmp_path, auth(password="not-the-password")),
        client(conf_dir, "agent-1", tmp_path, auth(user="mallory")),
    ]
    missing, wrong, unknown = run_team(procs, tmp_path, conf_dir, ["--iterations", "1", "--dt", "0.002"], confs)
    assert not missing["opened"] and not wrong["opened"] and not unknown["opened"]


@pytest.mark.parametrize("auth", ["password", "both"])
def test_passwords_over_tls_and_both_credentials_keep_out_whoever_lacks_one(procs, tmp_path, auth):
    """Issue 27 item 11: `--auth password` over TLS, and `--auth both` (a certificate and a
    password each). The team runs as `dilic simulate` does (run_team); a wrong password
    and an unknown user do not get in, and with both, neither does a right password
    without a certificate of the team nor a certificate without its password."""
    certs = tmp_path / "certs"
    make_test_ca(certs, *TEAM)
    conf_dir = lockdown(procs, tmp_path, "--auth", auth, "--certs", str(certs), "--endpoint",
                        f"tls/localhost:{free_port()}")
    member = json.loads((conf_dir / "agent-1.json5").read_text())
    assert member["transport"]["auth"]["usrpwd"]["user"] == "agent-1"
    assert ("connect_certificate" in member["transport"]["link"]["tls"]) == (auth == "both")

    def edit(**usrpwd):
        def apply(conf):
            if usrpwd.pop("no_cert", False):
                for k in ("connect_certificate", "connect_private_key"):
                    conf["transport"]["link"]["tls"].pop(k)
            if usrpwd.pop("no_password", False):
                conf["transport"].pop("auth")
            conf["transport"].get("auth", {}).get("usrpwd", {}).update(usrpwd)
        return apply

    confs = [client(conf_dir, "agent-1", tmp_path, edit(password="not-the-password")),
             client(conf_dir, "agent-1", tmp_path, edit(user="mallory"))]
    if auth == "both":
        confs += [client(conf_dir, "agent-1", tmp_path, edit(no_cert=True)),
                  client(conf_dir, "agent-1", tmp_path, edit(no_password=True))]
    results = run_team(procs, tmp_path, conf_dir, ["--iterations", "1", "--dt", "0.002"], confs)
    assert not any(r["opened"] for r in results), results


def test_lockdown_refuses_what_it_cannot_secure(procs, tmp_path):
    p = procs.start("lockdown", "--out", str(tmp_path / "a"), "--endpoint", "tcp/127.0.0.1:7447", name="plain")
    assert procs.wait(p, 30) == 2
    assert "--auth mtls needs a tls/ endpoint" in procs.log(p)
    # a password over plain tcp has no integrity: refused unless asked for, with the reason
    p = procs.start("lockdown", "--out", str(tmp_path / "c"), "--auth", "password", "--endpoint",
                    "tcp/127.0.0.1:7447", name="password-tcp")
    assert procs.wait(p, 30) == 2
    assert "no integrity" in procs.log(p) and "--insecure-transport" in procs.log(p)
    assert not (tmp_path / "c").exists()
    p = procs.start("lockdown", "--out", str(tmp_path / "b"), "--certs", str(tmp_path), name="nocerts")
    assert procs.wait(p, 30) == 2
    assert "missing ca.pem" in procs.log(p) and "make-test-ca.sh" in procs.log(p)


def test_no_member_certificate_can_serve_as_the_router(procs, tmp_path):
    """The attack of issue 14: a router run with a member's certificate (agent-3's, or the
    operator's), no access list, and agent 1's own configuration redirected to it (a DNS
    or ARP redirect). Only the router's certificate is a server certificate with the
    router's names: agent 1 refuses the others and takes no configuration from them."""
    certs = tmp_path / "certs"
    make_test_ca(certs, *TEAM, "agent-3")
    assert not (certs / "ca.key").exists() and (tmp_path / "certs.ca" / "ca.key").exists()  # the CA key apart
    port, *fakes = free_ports(4)  # the router's, and one for each fake router below
    conf_dir = lockdown(procs, tmp_path, "--certs", str(certs), "--endpoint", f"tls/localhost:{port}",
                        "--listen", f"tls/127.0.0.1:{port}")

    def fake_router(cert: str) -> tuple[int, Path]:
        conf = json.loads((conf_dir / "router.json5").read_text())
        fake = fakes.pop()
        conf["listen"]["endpoints"] = [f"tls/127.0.0.1:{fake}"]
        conf["transport"]["link"]["tls"].update(listen_certificate=str(certs / f"{cert}.pem"),
                                                listen_private_key=str(certs / f"{cert}.key"))
        conf.pop("access_control", None)
        path = tmp_path / f"fake-{cert}.json5"
        path.write_text(json.dumps(conf))
        return fake, path

    outcomes = {}
    for cert in ("agent-3", "operator", "router"):  # the router's own certificate: the control
        fake, path = fake_router(cert)
        r = procs.start("router", "--zenoh-config", str(path), name=f"fake-{cert}")
        wait_until(lambda: "router listening" in procs.log(r), 30, "the fake router to listen")
        redirected = client(conf_dir, "agent-1", tmp_path,
                            lambda c: c["connect"].update(endpoints=[f"tls/localhost:{fake}"]))
        a = procs.start("agent", "--id", "1", "--zenoh-config", str(redirected), "--join-timeout", "4",
                        name=f"agent1-to-{cert}")
        code = procs.wait(a, 60)
        outcomes[cert] = (code, procs.log(a))
    for cert in ("agent-3", "operator"):
        code, log = outcomes[cert]
        assert code != 0 and "configured" not in log and "no coordinator" not in log, (cert, log)
    # with the router's certificate the session opens, and only the missing coordinator ends it
    code, log = outcomes["router"]
    assert code != 0 and "no coordinator of experiment 'paper' answered" in log, log


def stranger_links(port: int, n: int):
    """n links to the router from a stranger: the even ones say nothing, the odd ones start a
    TLS handshake and stop. Yields each socket as it is opened."""
    import socket

    for k in range(n):
        s = socket.create_connection(("127.0.0.1", port), timeout=5)
        if k % 2:
            s.sendall(b"\x16\x03\x01\x02\x00")  # the start of a TLS ClientHello, never finished
        yield s


def test_a_flood_of_idle_connections_leaves_room_for_the_team(procs, tmp_path):
    """1500 strangers open a link to the router's TLS port, some starting a handshake, and
    say nothing more, more than the 1000 the router lets wait at once: a member's session
    still opens within 2 s. (On zenoh 1.10 here the default accept settings passed this
    too, at 1000; the router's configuration sets accept_timeout 2 s and lets 1000 wait at
    once; what it does to the links themselves is the next test's.)"""
    import resource
    import time

    import zenoh

    soft, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
    if soft != resource.RLIM_INFINITY and soft < 4096:  # 1500 links here and at the router (it inherits it)
        if hard != resource.RLIM_INFINITY and hard < 4096:
            pytest.skip(f"1500 links need more open files than this process may have ({hard}): raise ulimit -n")
        resource.setrlimit(resource.RLIMIT_NOFILE, (4096, hard))
    certs = tmp_path / "certs"
    make_test_ca(certs, *TEAM)
    port = free_port()
    conf_dir = lockdown(procs, tmp_path, "--certs", str(certs), "--endpoint", f"tls/localhost:{port}")
    router = json.loads((conf_dir / "router.json5").read_text())
    assert router["listen"]["endpoints"] == [f"tls/localhost:{port}"]  # only the address it is given
    assert router["transport"]["unicast"] == {"accept_timeout": 2000, "accept_pending": 1000, "max_sessions": 1000}
    assert router["transport"]["shared_memory"] == {"enabled": False}
    r = procs.start("router", "--zenoh-config", str(conf_dir / "router.json5"), name="router")
    wait_until(lambda: "router listening" in procs.log(r), 30, "the router to listen")
    strangers = []
    try:
        for s in stranger_links(port, 1500):
            strangers.append(s)  # each closed at the end, even if a later one fails
        t0 = time.monotonic()
        session = zenoh.open(zenoh.Config.from_file(str(conf_dir / "operator.json5")))
        opened = time.monotonic() - t0
        session.close()
    finally:
        for s in strangers:
            s.close()
    assert opened < 2.0, f"a member's session took {opened:.2f} s to open"


def test_sessions_of_a_certificate_with_no_role_leave_room_for_the_team(procs, tmp_path):
    """Issue 23 item 6: 400 sessions opened with a valid certificate that has no role
    (agent-3's, of the team's CA). With Zenoh's shared memory on, the router refused every
    session after the 351st (each took a counter of a fixed pool), the team's too, and
    warned once per session (561 lines here). Now a member's session opens within 2 s beside
    them, and the router names the roleless certificate once per 10 s."""
    import re
    import time

    from .netns import HOLD, OPEN
    from .procs import read_line

    certs = tmp_path / "certs"
    make_test_ca(certs, *TEAM, "agent-3")
    conf_dir = lockdown(procs, tmp_path, "--certs", str(certs), "--endpoint", f"tls/localhost:{free_port()}")
    r = procs.start("router", "--zenoh-config", str(conf_dir / "router.json5"), name="router")
    wait_until(lambda: "router listening" in procs.log(r), 30, "the router to listen")
    t0 = time.monotonic()

    def roleless(conf):
        tls = conf["transport"]["link"]["tls"]
        tls["connect_certificate"], tls["connect_private_key"] = str(certs / "agent-3.pem"), str(certs / "agent-3.key")

    rogue = client(conf_dir, "agent-1", tmp_path, roleless)
    holders = []
    try:
        for _ in range(4):
            holders.append(subprocess.Popen([sys.executable, "-c", HOLD, str(rogue), "100"], stdin=subprocess.PIPE,
                                            stdout=subprocess.PIPE, text=True))
        held = [read_line(h, 120, "the roleless sessions to open").split() for h in holders]
        assert sum(int(h[0]) for h in held if h) == 400, held
        opened = {name: subprocess.run([sys.executable, "-c", OPEN, str(conf_dir / f"{name}.json5")],
                                       capture_output=True, text=True, timeout=60).stdout.strip()
                  for name in ("operator", "agent-1")}
    finally:
        for h in holders:
            leave(h)
    elapsed = time.monotonic() - t0
    assert all(not o.startswith("fail") and float(o) < 2.0 for o in opened.values()), opened
    warned = [line for line in procs.log(r).splitlines() if line.startswith("warning: agent-3")]
    # once when the first session comes, then at most once per 10 s (not once per session)
    assert 1 <= len(warned) <= 1 + int(elapsed // 10), f"{len(warned)} warnings of agent-3's sessions in {elapsed:.0f} s"
    assert re.match(r"warning: agent-3 has \d+ sessions? \(", warned[0]), warned[0]
    assert "no role in the team's access list" in warned[0], warned[0]


WAIT = 40  # s, for the idle links to be closed


def test_the_router_closes_idle_links_and_a_member_gets_in_beside_them(procs, tmp_path):
    """Issue 27 item 8, the behaviour behind the configuration: strangers' links that say
    nothing, or start a TLS handshake and stop, are closed by the router (each socket sees
    the close), and a member's session opens while they wait. Measured here: 200 such
    links closed after 10-30 s, not the 2 s of the configuration's accept_timeout, which
    does not bound Zenoh's TLS handshake (10 s; the listener takes them a batch at a time)."""
    import selectors
    import time

    import zenoh

    conf_dir, _ = locked_team(procs, tmp_path)
    endpoint = json.loads((conf_dir / "router.json5").read_text())["listen"]["endpoints"][0]
    port = int(endpoint.rsplit(":", 1)[1])
    sel, opened_at, closed_after, started = selectors.DefaultSelector(), {}, {}, set()
    try:
        for k, s in enumerate(stranger_links(port, 200)):
            if k % 2:
                started.add(s)
            s.setblocking(False)
            sel.register(s, selectors.EVENT_READ)
            opened_at[s] = time.monotonic()
        t0 = time.monotonic()
        session = zenoh.open(zenoh.Config.from_file(str(conf_dir / "operator.json5")))
        opened = time.monotonic() - t0
        session.close()
        deadline = time.monotonic() + WAIT
        while len(closed_after) < len(opened_at) and time.monotonic() < deadline:
            for key, _ in sel.select(timeout=0.1):
                s = key.fileobj
                try:
                    data = s.recv(4096)
                except ConnectionError:
                    data = b""
                if not data:  # the router closed it (anything else it sent is an alert before the close)
                    closed_after[s] = time.monotonic() - opened_at[s]
                    sel.unregister(s)
    finally:
        for s in opened_at:
            s.close()
    assert opened < 2.0, f"a member's session took {opened:.2f} s to open beside 200 idle links"
    def seen(kind):
        closed = sorted(t for s, t in closed_after.items() if (s in started) == kind)
        left = sum(1 for s in opened_at if (s in started) == kind and s not in closed_after)
        return (f"{len(closed)} closed after {closed[0]:.1f}-{closed[-1]:.1f} s" if closed else "none closed") + \
            f", {left} open after {WAIT} s"

    what = f"silent links: {seen(False)}; links with a handshake begun: {seen(True)}"
    assert len(closed_after) == len(opened_at), what  # none is held for good


def test_dilic_router_listens_only_where_it_is_told(procs):
    p = procs.start("router", name="router")
    assert procs.wait(p, 30) == 2 and "give --listen ENDPOINT" in procs.log(p)


def twin(conf_dir: Path, tmp_path: Path, agent: int | None, *forged: str) -> subprocess.Popen:
    """A second session holding agent ``agent``'s certificate and presence token (None:
    the coordinator's certificate and its token) and the ``forged`` tokens."""
    out = tmp_path / f"twin-{len(list(tmp_path.glob('twin-*')))}.out"
    conf, token = ((conf_dir / "coordinator.json5", keys.coordinator_alive("paper")) if agent is None
                   else (conf_dir / f"agent-{agent}.json5", keys.agent_alive("paper", agent)))
    with open(out, "w") as f:
        p = subprocess.Popen([sys.executable, str(Path(__file__).parent / "twin.py"), str(conf), token, *forged],
                             stdin=subprocess.PIPE, stdout=f, text=True)
    wait_until(lambda: "ready" in out.read_text() or p.poll() is not None, 60, "the twin session")
    assert p.poll() is None, "the twin's session did not open"
    return p


def leave(p: subprocess.Popen) -> None:
    p.stdin.close()
    try:
        p.wait(timeout=30)
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()


def locked_team(procs, tmp_path) -> tuple[Path, subprocess.Popen]:
    certs = tmp_path / "certs"
    make_test_ca(certs, *TEAM)
    conf_dir = lockdown(procs, tmp_path, "--certs", str(certs), "--endpoint", f"tls/localhost:{free_port()}")
    r = procs.start("router", "--zenoh-config", str(conf_dir / "router.json5"), name="router")
    wait_until(lambda: "router listening" in procs.log(r), 30, "the router to listen")
    return conf_dir, r


def start_team(procs, tmp_path, conf_dir: Path, args: list[str], agents_after: str | None = None) -> subprocess.Popen:
    """The coordinator and both agents; ``agents_after``: the agents start once the
    coordinator's log says that."""
    co = procs.start("coordinator", *args, "--zenoh-config", str(conf_dir / "coordinator.json5"),
                     "--out", str(tmp_path / "run"), "--verbose", name="co")
    if agents_after is not None:
        wait_logs(procs, lambda: agents_after in procs.log(co), 60, agents_after, co)
    for i in (1, 2):
        procs.start("agent", "--id", str(i), "--zenoh-config", str(conf_dir / f"agent-{i}.json5"),
                    "--checkpoint", str(tmp_path / f"agent-{i}.npz"), name=f"agent{i}")
    return co


DOUBLED = "agent 1's credential is held by 2 sessions at the router"


def wait_logs(procs, cond, timeout: float, what: str, *shown: subprocess.Popen) -> None:
    try:
        wait_until(cond, timeout, what)
    except AssertionError as err:
        raise AssertionError("\n".join([str(err), *(procs.log(p) for p in shown)])) from None


def test_a_second_session_of_a_member_holds_the_team_until_it_leaves(procs, tmp_path):
    """Issue 14: a session with agent 1's certificate and token, open before the team
    joins. Zenoh accepts it; the router reports every authenticated session, so the
    coordinator counts agent 1 absent and starts no trial while two sessions hold its
    credential; once the second leaves, the run is the one `dilic simulate` gives. The
    router's session tokens are its own: the twin's forgery of one, saying that agent 2
    has a second session, is stopped by the access list."""
    conf_dir, router = locked_team(procs, tmp_path)
    t = twin(conf_dir, tmp_path, 1, keys.router_session("agent-2", "5" * 32))
    args = ["--iterations", "3"]
    try:
        # the agents start once the coordinator holds the twin's token for agent 1's: the
        # real agent 1 then asks for its configuration while that token is up (it was
        # sent away as "already running" before, and the team waited for the twin)
        co = start_team(procs, tmp_path, conf_dir, args, agents_after="agent 1: joined")
        wait_logs(procs, lambda: "held by 2 sessions" in procs.log(co) and "agent 2: joined" in procs.log(co), 60,
                  "the coordinator to see two sessions and agent 2", co, router, *procs.started("agent"))
        assert "started" not in procs.log(co)
        assert "warning: agent-1 has 2 sessions" in procs.log(router)
    finally:
        leave(t)
    assert procs.wait(co, 240) == 0, procs.log(co)
    log = procs.log(co)
    assert "agent 1: one session again" in log and "gone" not in log and "agent 2: its credential" not in log, log
    assert (tmp_path / "run" / "metrics.csv").read_text() == simulated_metrics(args, tmp_path / "sim")


def test_a_second_session_that_puts_states_before_the_trials_changes_no_number(procs, tmp_path):
    """Issue 23, item 2 (the probe's attack): a session with agent 1's certificate, open
    before the team joins, puts agent 1's sample-0 states of trials 1-3 (q[1] + 1e-3) for
    3 s while the team is held, and leaves. Agent 2 used to keep them and refuse the real
    ones as a second state for the same sample: every trial read complete, with other
    numbers. They do not carry the trial starts' nonces: refused, counted, and the run is
    `dilic simulate`'s."""
    from dilic.agents.services.coordinator import agent_slice
    from dilic.protocol.messages import NOT_THIS_START

    conf_dir, router = locked_team(procs, tmp_path)
    t = twin(conf_dir, tmp_path, 1)
    args = ["--iterations", "3"]
    c1 = agent_slice(experiment(*cli_overrides(args)), 1)
    try:
        co = start_team(procs, tmp_path, conf_dir, args, agents_after="agent 1: joined")
        wait_logs(procs, lambda: "held by 2 sessions" in procs.log(co) and "agent 2: joined" in procs.log(co), 60,
                  "the coordinator to see two sessions and agent 2", co, router, *procs.started("agent"))
        for k in (1, 2, 3):
            state = dict(experiment="paper", iteration=k, sample=0, agent=1, qd=list(c1.initial_qd),
                         q=[c1.initial_q[0], c1.initial_q[1] + 1e-3], tau_l=[0.0, 0.0], gamma_hat=[0.0, 0.0])
            t.stdin.write(f"put 1.0 {keys.agent_state('paper', 1)} {json.dumps(state)}\n")
            t.stdin.flush()
        wait_until(lambda: (tmp_path / "twin-0.out").read_text().count('"put"') == 3, 30, "the twin's states")
        assert "started" not in procs.log(co)  # all of it while the team was held
    finally:
        leave(t)
    assert procs.wait(co, 240) == 0, procs.log(co)
    assert (tmp_path / "run" / "metrics.csv").read_text() == simulated_metrics(args, tmp_path / "sim")
    (agent2,) = procs.started("agent2")
    assert procs.wait(agent2, 30) == 0
    assert NOT_THIS_START.format("state") in procs.log(agent2), procs.log(agent2)


def test_a_second_session_during_a_trial_stops_it_and_the_run_goes_on(procs, tmp_path):
    """The same session, opened while trial 2 runs: that trial stops (its rows say why),
    the next trial waits until it has left, and the run completes the rest."""
    import csv

    conf_dir, router = locked_team(procs, tmp_path)
    co = start_team(procs, tmp_path, conf_dir, ["--iterations", "5"])
    wait_logs(procs, lambda: "trial 2: started" in procs.log(co), 120, "trial 2", co, *procs.started("agent"))
    t = twin(conf_dir, tmp_path, 1)
    try:
        wait_logs(procs, lambda: "held by 2 sessions" in procs.log(co), 60, "the coordinator to see two sessions",
                  co, router)
    finally:
        leave(t)
    assert procs.wait(co, 240) == 0, procs.log(co)
    log = procs.log(co)
    assert "agent 1: one session again" in log and "gone" not in log, log
    with open(tmp_path / "run" / "metrics.csv") as f:
        status = {int(r["iteration"]): r["status"] for r in csv.DictReader(f)}
    stopped = [k for k, s in status.items() if s != "complete"]
    assert len(stopped) == 1 and status[stopped[0]] == f"stopped: {DOUBLED}", status
    assert sorted(status) == [1, 2, 3, 4, 5] and stopped[0] >= 2, status


@pytest.mark.parametrize("widened", [False, True], ids=["acl", "acl-widened"])
def test_a_members_forgeries_from_its_own_session_while_a_trial_runs_change_no_number(procs, tmp_path, widened):
    """Agent 2, admitted, forges from its own session once trial 2 runs: agent 1's
    states, a stop of trial 2, the experiment's end (tests/forger.py). The access list
    lets a member write its own keys only: the run is `dilic simulate`'s. The positive
    control widens agent 2's write rule to those keys: the forgeries then land."""
    conf_dir, router = locked_team(procs, tmp_path)
    if widened:
        conf = json.loads((conf_dir / "router.json5").read_text())
        rule = next(r for r in conf["access_control"]["rules"] if r["id"] == "agent-2 writes")
        rule["key_exprs"] += [keys.agent_state("paper", 1), keys.trial_stop("paper"), keys.end("paper")]
        (conf_dir / "router.json5").write_text(json.dumps(conf))
        procs.close()  # the router again, with the widened rule
        r = procs.start("router", "--zenoh-config", str(conf_dir / "router.json5"), name="router-widened")
        wait_until(lambda: "router listening" in procs.log(r), 30, "the router to listen")
    args = ["--iterations", "3"]
    co = procs.start("coordinator", *args, "--zenoh-config", str(conf_dir / "coordinator.json5"),
                     "--out", str(tmp_path / "run"), "--verbose", name="co")
    procs.start("agent", "--id", "1", "--zenoh-config", str(conf_dir / "agent-1.json5"),
                "--checkpoint", str(tmp_path / "agent-1.npz"), name="agent1")
    forger = procs.start("agent", "--id", "2", "--zenoh-config", str(conf_dir / "agent-2.json5"),
                         "--checkpoint", str(tmp_path / "agent-2.npz"), name="agent2-forger",
                         program=[sys.executable, str(Path(__file__).parent / "forger.py")])
    wait_logs(procs, lambda: "forged at trial 2" in procs.log(forger), 180, "agent 2 to forge in trial 2", co, forger)
    code = procs.wait(co, 240)
    metrics = (tmp_path / "run" / "metrics.csv")
    same = code == 0 and metrics.exists() and metrics.read_text() == simulated_metrics(args, tmp_path / "sim")
    if widened:
        assert not same, procs.log(co)  # the forgeries got through: the test can tell
    else:
        assert same, procs.log(co)


def test_a_twin_of_the_coordinators_credential_stops_the_trial_and_holds_the_next(procs, tmp_path):
    """Treated as strictly as an agent's twin (issue 23 item 7): a second session with
    the coordinator's certificate, opened while trial 2 runs, stops it; no trial starts
    until it has left; the run completes the rest. The warning comes once, not per change."""
    import csv

    conf_dir, router = locked_team(procs, tmp_path)
    # trials of up to 30 s simulated (about 10 s here): the twin, a process of its own that
    # took up to 4.6 s to be seen under load, comes while trial 2 runs
    co = start_team(procs, tmp_path, conf_dir, ["--iterations", "4", "--set", "T=30.0"])
    wait_logs(procs, lambda: "trial 2: started" in procs.log(co), 120, "trial 2", co, *procs.started("agent"))
    t = twin(conf_dir, tmp_path, None)
    try:
        wait_logs(procs, lambda: "waits until the coordinator's credential is held by one session" in procs.log(co),
                  60, "the coordinator to hold the next trial", co, router)
        assert "trial 3: started" not in procs.log(co)
    finally:
        leave(t)
    assert procs.wait(co, 240) == 0, procs.log(co)
    log = procs.log(co)
    assert "the coordinator's credential: one session again" in log, log
    assert log.count("another process has it; no trial runs until one session is left") == 1, log  # warned once
    with open(tmp_path / "run" / "metrics.csv") as f:
        status = {int(r["iteration"]): r["status"] for r in csv.DictReader(f)}
    stopped = [k for k, s in status.items() if s != "complete"]
    assert stopped == [2] and status[2] == "stopped: the coordinator's credential is held by 2 sessions at the router"
    assert sorted(status) == [1, 2, 3, 4], status
