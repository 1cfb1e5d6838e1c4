"""`dilic agent ...` that, from its own admitted session, also forges what another
member or the coordinator would send, once trial 2 has started: agent 1's states of
trial 2's first samples, a stop of trial 2, the experiment's end (for tests of the
access list: a member writes only its own keys).

    python tests/forger.py agent --id 2 --zenoh-config agent-2.json5 ...
"""

import sys

import zenoh

from dilic.agents.services.service import AgentService
from dilic.cli.main import app
from dilic.protocol import keys
from dilic.protocol.codec import encode
from dilic.protocol.messages import AgentState, End, TrialStart, TrialStop

original = AgentService._on_start


def put(bus, key, msg) -> None:
    """As the bus publishes a message of one part, to the others only: this agent
    itself runs on as if it had sent nothing."""
    bus.session.put(key, encode(msg), allowed_destination=zenoh.Locality.REMOTE)


def forging_start(self, key, msg):
    original(self, key, msg)
    if isinstance(msg, TrialStart) and msg.iteration == 2:
        exp = self.experiment
        for s in range(5):
            put(self.bus, keys.agent_state(exp, 1), AgentState(  # the start's nonce: agent 2 saw it
                experiment=exp, iteration=2, nonce=msg.nonce, sample=s, agent=1, q=[9.0, 9.0], qd=[9.0, 9.0], tau_l=[0.0, 0.0],
                gamma_hat=[0.0, 0.0]))
        put(self.bus, keys.trial_stop(exp), TrialStop(experiment=exp, iteration=2, nonce=msg.nonce, reason="forged by agent 2",
                                                      at_sample=50))
        put(self.bus, keys.end(exp), End(experiment=exp, reason="forged by agent 2"))
        print(f"forged at trial 2 from agent {self.id}'s session", file=sys.stderr, flush=True)


AgentService._on_start = forging_start
sys.argv = ["dilic", *sys.argv[1:]]
app()
