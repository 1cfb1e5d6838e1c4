"""Key expressions, all under ``dilic/<experiment>/`` but the router's session
tokens (the README lists them)."""

import re


def root(experiment: str) -> str:
    return f"dilic/{experiment}"


def agent_state(experiment: str, agent: int) -> str:
    return f"dilic/{experiment}/agent/{agent}/state"


def agent_config(experiment: str, agent: int) -> str:
    return f"dilic/{experiment}/agent/{agent}/config"


def agent_report(experiment: str, agent: int) -> str:
    return f"dilic/{experiment}/agent/{agent}/report"


def agent_reports(experiment: str) -> str:
    return f"dilic/{experiment}/agent/*/report"


def trial_start(experiment: str) -> str:
    return f"dilic/{experiment}/trial/start"


def trial_stop(experiment: str) -> str:
    return f"dilic/{experiment}/trial/stop"


def trial_end(experiment: str) -> str:
    return f"dilic/{experiment}/trial/end"


def agent_halted(experiment: str, agent: int) -> str:
    return f"dilic/{experiment}/agent/{agent}/halted"


def agents_halted(experiment: str) -> str:
    return f"dilic/{experiment}/agent/*/halted"


def agent_hello(experiment: str, agent: int) -> str:
    return f"dilic/{experiment}/agent/{agent}/hello"


def agent_status(experiment: str, agent: int) -> str:
    return f"dilic/{experiment}/agent/{agent}/status"


def agent_statuses(experiment: str) -> str:
    return f"dilic/{experiment}/agent/*/status"


def team_status(experiment: str) -> str:
    return f"dilic/{experiment}/status"


def agent_alive(experiment: str, agent: int) -> str:
    """Liveliness token of an agent process, declared once it is configured and ready."""
    return f"dilic/{experiment}/alive/agent/{agent}"


def alive(experiment: str) -> str:
    return f"dilic/{experiment}/alive/**"


def coordinator_alive(experiment: str) -> str:
    return f"dilic/{experiment}/alive/coordinator"


def clock(experiment: str) -> str:
    """The coordinator's clock (a query): agents measure their offset from it."""
    return f"dilic/{experiment}/control/clock"


def stop_request(experiment: str) -> str:
    return f"dilic/{experiment}/control/stop"


def end(experiment: str) -> str:
    return f"dilic/{experiment}/control/end"


def router_session(identity: str, zid: str) -> str:
    """Liveliness token ``dilic router`` holds for each session it authenticated:
    the session's identity (certificate common name or user name) and Zenoh id.
    ``@router`` is a verbatim chunk: no wildcard over a team's keys matches it, and
    the access list lets no member declare it."""
    return f"dilic/@router/session/{identity}/{zid}"


def router_sessions() -> str:
    return "dilic/@router/session/*/*"


IDENTITY = re.compile(r"[A-Za-z0-9_.-]+")  # an identity that can be a key chunk


def session_of(key: str) -> tuple[str, str] | None:
    """(identity, zid) of a :func:`router_session` key, or None."""
    parts = key.split("/")
    if len(parts) == 5 and parts[:3] == ["dilic", "@router", "session"]:
        return parts[3], parts[4]
    return None


def agent_id(key: str) -> int | None:
    """The agent id in ``dilic/<experiment>/.../agent/<id>[/...]``, or None."""
    parts = key.split("/")
    for i, p in enumerate(parts[:-1]):
        if p == "agent" and parts[i + 1].isdigit():
            return int(parts[i + 1])
    return None


_KINDS = {  # the last chunks of a key: the kind of message that travels on it
    ("agent", "state"): "state", ("agent", "hello"): "hello", ("agent", "halted"): "halted",
    ("agent", "report"): "report", ("agent", "status"): "status", ("agent", "config"): "agent_config",
    ("trial", "start"): "trial_start", ("trial", "stop"): "trial_stop", ("trial", "end"): "trial_end",
    ("control", "clock"): "clock", ("control", "stop"): "stop_request", ("control", "end"): "end",
}


def kind_of(key: str) -> str | None:
    """The kind of message a key of :mod:`keys` carries (a query's key: its answer's kind), or None."""
    parts = key.split("/")
    if len(parts) == 5 and parts[2] == "agent":
        return _KINDS.get(("agent", parts[4]))
    if len(parts) == 4:
        return _KINDS.get((parts[2], parts[3]))
    if len(parts) == 3 and parts[2] == "status":
        return "team_status"
    return None
