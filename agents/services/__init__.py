"""The processes of a run and their loops: the agent service (``service``: its inbox,
stepper, trial runner and checkpointer beside it), the coordinator (``coordinator``),
their networked nodes (``node``), the compiled team engine (``team``), the in-process
simulation (``simulate``) and a team started on this host (``launch``).

It may import everything below it (core, configuration, transport, results), never
the studies.
"""
