"""Tries to join a locked-down team, read its keys and write well-formed messages
on them, until stdin closes (for tests). Prints one JSON line: whether the
session opened (and why not), how many samples it received per key, and which
of the team's keys it saw a subscriber on (``listeners``, through a publisher's
matching status) or a queryable on (``servers``, through a querier's).

    python tests/intruder.py CONFIG.json5 EXPERIMENT

CONFIG is a client session configuration (the credentials to try). Once its
subscriptions are declared it prints {"ready": true}.
"""

import json
import sys
import threading
import time
from collections import Counter

import zenoh

from dilic.protocol import keys
from dilic.protocol.codec import encode
from dilic.protocol.messages import AgentState, End, TrialStop

path, exp = sys.argv[1], sys.argv[2]
done = threading.Event()
threading.Thread(target=lambda: (sys.stdin.read(), done.set()), daemon=True).start()
try:
    session = zenoh.open(zenoh.Config.from_file(path))
except Exception as err:
    print(json.dumps({"opened": False, "error": str(err)}), flush=True)
    sys.exit(0)

received: Counter[str] = Counter()
lock = threading.Lock()


def count(sample) -> None:
    with lock:
        received[str(sample.key_expr)] += 1  # a key seen by several of its subscriptions counts for each


with session:
    # Wildcards, and each key of the team on its own (an ACL grants keys, not wildcards over them).
    data = [f"{keys.root(exp)}/**", keys.trial_start(exp), keys.trial_stop(exp), keys.end(exp)]
    data += [k for i in (1, 2, 3) for k in (keys.agent_state(exp, i), keys.agent_hello(exp, i),
                                            keys.agent_report(exp, i), keys.agent_status(exp, i))]
    alive = [keys.alive(exp), keys.coordinator_alive(exp)] + [keys.agent_alive(exp, i) for i in (1, 2, 3)]
    subs = [session.declare_subscriber(k, count) for k in data]
    subs += [session.liveliness().declare_subscriber(k, count, history=True) for k in alive]
    # Declarations: who listens on, and who serves, each key of the team (what the map shows).
    team = [k for k in data[1:]] + [keys.agent_halted(exp, i) for i in (1, 2, 3)]
    remote = zenoh.Locality.REMOTE  # not its own subscriptions above
    pubs = {k: session.declare_publisher(k, allowed_destination=remote) for k in team}
    queriers = {k: session.declare_querier(k, allowed_destination=remote)
                for k in [keys.agent_config(exp, i) for i in (1, 2, 3)] + [keys.team_status(exp), keys.stop_request(exp)]}
    print(json.dumps({"ready": True}), flush=True)
    # Messages that would change the team's numbers if they got through.
    forged = [(keys.trial_stop(exp), TrialStop(experiment=exp, iteration=k, nonce=0, reason="intruder")) for k in range(1, 6)]
    forged += [(keys.agent_state(exp, 1), AgentState(experiment=exp, iteration=k, nonce=0, sample=s, agent=1,
                                                      q=[9.0, 9.0], qd=[9.0, 9.0], tau_l=[0.0, 0.0],
                                                      gamma_hat=[0.0, 0.0]))
               for k in range(1, 6) for s in range(3)]
    forged.append((keys.end(exp), End(experiment=exp, reason="intruder")))
    sent = 0
    listeners: set[str] = set()  # seen at any time while the team ran
    servers: set[str] = set()
    while not done.is_set():
        listeners.update(k for k, p in pubs.items() if p.matching_status.matching)
        servers.update(k for k, q in queriers.items() if q.matching_status.matching)
        for key, msg in forged:
            session.put(key, encode(msg), allowed_destination=zenoh.Locality.REMOTE)  # not to itself
            sent += 1
        try:  # ask for a slice and for the team's status
            replies = list(session.get(keys.agent_config(exp, 1), timeout=0.2))
            replies += list(session.get(keys.team_status(exp), timeout=0.2))
            for r in replies:
                if r.ok is not None:
                    received["reply:" + str(r.ok.key_expr)] += 1
        except Exception:
            pass
        time.sleep(0.02)
    for s in subs:
        s.undeclare()
    with lock:
        print(json.dumps({"opened": True, "sent": sent, "received": dict(received), "listeners": sorted(listeners),
                          "servers": sorted(servers)}), flush=True)
