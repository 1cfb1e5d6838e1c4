"""The pure core of dilic (plant, reference, graph, impedance model, controller,
learner, trial lengths, metrics) and, apart from it, the agent and coordinator
services that drive the core over a bus.

Nothing under the core modules imports a network library; the services talk only
through :class:`dilic.agents.bus.Bus`.
"""
