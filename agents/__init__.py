"""dilic's agents, in layers; imports point down only (``tests/test_layout.py``):

    studies/     sweeps over many runs                         (imported by no one here)
    services/    the agent, the coordinator, their loops, the engines
    results/     the results folder, checkpoints, recordings, exports, plots, live view
    transport/   the bus interface, the in-memory bus, Zenoh
    config/      the typed experiment, read by every layer
    core/        the pure law and arm models: no file, no network
    errors       the error root, shared by all

Nothing in ``core`` imports a network library; the services talk only through
:class:`dilic.agents.transport.bus.Bus`.
"""
