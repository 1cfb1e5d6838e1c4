"""One error root for dilic; each subclass also inherits the builtin it resembles,
so callers can catch either."""


class DilicError(Exception):
    """Root of every error dilic raises on purpose."""


class ConfigError(DilicError, ValueError):
    """A configuration that cannot run; the message names the field and the fix."""


class GraphError(ConfigError):
    """A communication graph that the law cannot use (e.g. a component without a leader)."""


class ProtocolError(DilicError, ValueError):
    """A wire message that was refused; the message says what was wrong with it."""


class TransportError(DilicError, RuntimeError):
    """The bus could not deliver or receive (session closed, peer unreachable)."""
