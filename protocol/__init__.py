"""Wire messages of dilic: versioned, strict schemas, their msgpack codec, and the
key expressions they travel on. Nothing here imports a transport."""

from .messages import (  # noqa: F401
    PROTOCOL_VERSION,
    AgentConfig,
    AgentReport,
    AgentState,
    LeaderSlice,
    Message,
    NeighbourSlice,
    TrialStart,
    TrialStop,
)
