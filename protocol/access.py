"""Who may read and write which keys: the team's access-control list.

Derived from the key table (``keys``) and the communication graph. Agent i
writes only its own keys, reads only its neighbours' states and hellos and the
coordinator's trial events, and asks only for its own configuration slice;
the coordinator writes the trial events and serves the slices; an operator
(``dilic stop``, ``dilic status``) may only ask the coordinator. Everything else
is denied.

Zenoh applies an access-control list only to what passes through the session
that holds it: so every process is a client of one router-mode session (``dilic
router``) that holds the list, with scouting off (peers would talk directly). The
subjects are the certificates' common names (mutual TLS) and/or user names
(user/password): ``coordinator``, ``operator`` and ``agent-<id>``.

No transport import here: these are plain dicts, written out as JSON5 session
configurations by ``dilic lockdown``.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field

from . import keys

AUTH_MODES = ("mtls", "password", "both")


@dataclass
class Role:
    """What one process does on the bus, as key expressions."""

    name: str  # the subject: certificate common name and/or user name
    writes: list[str] = field(default_factory=list)  # put
    reads: list[str] = field(default_factory=list)  # subscribe
    serves: list[str] = field(default_factory=list)  # queryables
    asks: list[str] = field(default_factory=list)  # queries
    tokens: list[str] = field(default_factory=list)  # liveliness tokens declared
    watches: list[str] = field(default_factory=list)  # liveliness tokens watched


def agent_name(agent: int) -> str:
    return f"agent-{agent}"


def team_roles(experiment: str, neighbours: Mapping[int, Iterable[int]]) -> list[Role]:
    """The roles of a team: ``neighbours[i]`` are the agents whose states agent i reads."""
    x = experiment
    roles = [Role(
        name="coordinator",
        writes=[keys.trial_start(x), keys.trial_stop(x), keys.trial_end(x), keys.end(x)],
        reads=[keys.agents_halted(x), keys.agent_reports(x), keys.agent_statuses(x)],
        serves=[keys.agent_config(x, "*"), keys.clock(x), keys.stop_request(x), keys.team_status(x)],
        tokens=[keys.coordinator_alive(x)],
        # the router's token per authenticated session: one session per member
        watches=[keys.agent_alive(x, "*"), keys.router_sessions()],
    )]
    for i, nbs in sorted(neighbours.items()):
        nbs = sorted(nbs)
        roles.append(Role(
            name=agent_name(i),
            writes=[keys.agent_state(x, i), keys.agent_hello(x, i), keys.agent_halted(x, i), keys.agent_report(x, i),
                    keys.agent_status(x, i)],
            reads=[k for j in nbs for k in (keys.agent_state(x, j), keys.agent_hello(x, j))]
            + [keys.trial_start(x), keys.trial_stop(x), keys.trial_end(x), keys.end(x)],
            asks=[keys.agent_config(x, i), keys.clock(x)],
            tokens=[keys.agent_alive(x, i)],
            watches=[keys.agent_alive(x, j) for j in nbs] + [keys.coordinator_alive(x)],
        ))
    roles.append(Role(name="operator", asks=[keys.stop_request(x), keys.team_status(x)]))
    return roles


def _intersect(a: str, b: str) -> bool:
    """Two key expressions (chunks may be ``*``) that some key matches both."""
    x, y = a.split("/"), b.split("/")
    return len(x) == len(y) and all(p == q or "*" in (p, q) for p, q in zip(x, y))


def _rule(rid: str, flow: str, messages: list[str], key_exprs: list[str]) -> dict | None:
    if not key_exprs:
        return None
    return {"id": rid, "permission": "allow", "flows": [flow], "messages": messages, "key_exprs": key_exprs}


def access_control(experiment: str, roles: list[Role], auth: str) -> dict:
    """The ``access_control`` section of the router's configuration.

    Ingress is what a client sends through the router, egress what the router
    hands it. A role learns of the subscribers only on the keys it writes (its
    publishers must learn who listens), of the queryables only on the keys it
    asks, and of the token watchers only on its own tokens: the team's map
    (who listens to what) is no one's but the router's. No data reaches a role
    unless a rule allows it, and nothing at all reaches or leaves a process that
    matches no subject (default deny)."""
    if auth not in AUTH_MODES:
        raise ValueError(f"auth must be one of {AUTH_MODES}, not {auth!r}")
    rules: list[dict] = []
    subjects, policies = [], []

    def declared(kind: str, mine: list[str]) -> list[str]:
        # the declarations (as declared: a wildcard stays one) of the other roles that meet my keys
        return sorted({k for o in roles for k in getattr(o, kind) if any(_intersect(k, m) for m in mine)})

    for r in roles:
        own = [
            _rule(f"{r.name} learns its listeners", "egress", ["declare_subscriber"], declared("reads", r.writes)),
            _rule(f"{r.name} learns its servers", "egress", ["declare_queryable"], declared("serves", r.asks)),
            _rule(f"{r.name} learns its watchers", "egress", ["declare_liveliness_subscriber"],
                  declared("watches", r.tokens)),
            _rule(f"{r.name} writes", "ingress", ["put"], r.writes),
            _rule(f"{r.name} receives", "egress", ["put"], r.reads),
            _rule(f"{r.name} subscribes", "ingress", ["declare_subscriber"], r.reads),
            _rule(f"{r.name} serves", "ingress", ["declare_queryable", "reply"], r.serves),
            _rule(f"{r.name} is asked", "egress", ["query"], r.serves),
            _rule(f"{r.name} asks", "ingress", ["query"], r.asks),
            _rule(f"{r.name} is answered", "egress", ["reply"], r.asks),
            _rule(f"{r.name} is present", "ingress", ["liveliness_token"], r.tokens),
            _rule(f"{r.name} watches", "ingress", ["declare_liveliness_subscriber", "liveliness_query"], r.watches),
            _rule(f"{r.name} sees", "egress", ["liveliness_token"], r.watches),
        ]
        own = [rule for rule in own if rule is not None]
        rules.extend(own)
        subject: dict = {"id": r.name}
        if auth in ("mtls", "both"):
            subject["cert_common_names"] = [r.name]
        if auth in ("password", "both"):
            subject["usernames"] = [r.name]
        subjects.append(subject)
        policies.append({"id": r.name, "rules": [rule["id"] for rule in own], "subjects": [r.name]})
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects, "policies": policies}


def router_config(*, listen: list[str], acl: dict, tls: dict | None, credentials_file: str | None) -> dict:
    """A router-mode session configuration holding the team's access-control list."""
    conf: dict = {
        "mode": "router",
        "listen": {"endpoints": listen},
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
        "access_control": acl,
    }
    # Strangers who open a link and then say nothing are dropped after 2 s (Zenoh's
    # default: 10 s), and up to 1000 of them may wait at once (default: 100), so that
    # a flood of idle connections leaves room for the team (docs/reliability.md).
    # Sessions: at most MAX_SESSIONS at once (Zenoh's default, said here), and shared
    # memory off: its extension takes a counter of a fixed pool per session, and 351
    # sessions of a certificate with no role took them all, holding everyone else out.
    transport: dict = {"unicast": {"accept_timeout": ACCEPT_TIMEOUT_MS, "accept_pending": ACCEPT_PENDING,
                                   "max_sessions": MAX_SESSIONS},
                       "shared_memory": {"enabled": False}}
    if tls is not None:
        transport["link"] = {"tls": tls}
    if credentials_file is not None:
        transport["auth"] = {"usrpwd": {"dictionary_file": credentials_file}}
    conf["transport"] = transport
    return conf


ACCEPT_TIMEOUT_MS = 2000  # a link that has not completed its handshake within this is closed
ACCEPT_PENDING = 1000  # links in their handshake at once
MAX_SESSIONS = 1000  # sessions open at the router at once, the team's and anyone else's


def client_config(*, connect: list[str], tls: dict | None, user: str | None = None,
                  password: str | None = None) -> dict:
    """A client session of one team member: it talks only to the router."""
    conf: dict = {
        "mode": "client",
        "connect": {"endpoints": connect},
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
    }
    transport: dict = {}
    if tls is not None:
        transport["link"] = {"tls": tls}
    if user is not None:
        transport["auth"] = {"usrpwd": {"user": user, "password": password}}
    if transport:
        conf["transport"] = transport
    return conf
