"""How messages travel: the bus interface and the in-memory bus (``bus``), the one
module that talks to Zenoh (``zenoh_bus``), free ports (``ports``) and the process's
real-time settings (``realtime``).

It may import the core, the configuration and the protocol, never the services,
results or studies: everything above talks to :class:`bus.Bus`, so the same agent
code runs in one process or over a network. A new transport is one new module here
that implements ``Bus``.
"""
