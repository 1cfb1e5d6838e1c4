"""Key expressions, all under ``dilic/<experiment>/`` (the README lists them)."""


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
