"""Publishes bad messages on an experiment's real keys until stdin closes (for tests).

    python tests/junk.py ENDPOINT[,ENDPOINT...] EXPERIMENT
"""

import json
import math
import sys
import threading
import time

import msgpack
import zenoh

from dilic.protocol.messages import PROTOCOL_VERSION

endpoints, exp = sys.argv[1].split(","), sys.argv[2]
state = dict(v=PROTOCOL_VERSION, kind="state", experiment=exp, iteration=1, nonce=0, sample=0, agent=1,
             q=[0.1, 0.2], qd=[0.0, 0.0], tau_l=[0.0, 0.0], gamma_hat=[0.0, 0.0])


def junk(agent: int) -> list[bytes]:
    s = dict(state, agent=agent)
    return [
        b"\x00garbage\xff" * 3,                                   # not msgpack
        b"",                                                      # empty
        msgpack.packb(dict(s, v=99)),                             # wrong protocol version
        msgpack.packb(dict(s, kind="teleport")),                  # unknown kind
        msgpack.packb(dict(s, kind="report")),                    # wrong kind for the key, and invalid
        msgpack.packb(dict(s, q=[0.1, 0.2, 0.3])),                # wrong vector length
        msgpack.packb(dict(s, q=[math.nan, 0.2])),                # NaN
        msgpack.packb(dict(s, qd=[math.inf, 0.0])),               # inf
        msgpack.packb(dict(s, agent=77)),                         # unknown agent id on a real key
        msgpack.packb(dict(s, iteration=10_000, sample=5)),       # a future trial
        msgpack.packb(dict(s, experiment="other")),               # another experiment
        msgpack.packb([1, 2, 3]),                                 # not a map
    ]


conf = zenoh.Config.from_json5(
    json.dumps({"mode": "peer", "connect": {"endpoints": endpoints}, "scouting": {"multicast": {"enabled": False}}}))
done = threading.Event()
threading.Thread(target=lambda: (sys.stdin.read(), done.set()), daemon=True).start()
with zenoh.open(conf) as session:
    keys = [f"dilic/{exp}/agent/{i}/state" for i in (1, 2)] + [
        f"dilic/{exp}/trial/start", f"dilic/{exp}/trial/stop", f"dilic/{exp}/agent/1/report",
        f"dilic/{exp}/agent/2/report", f"dilic/{exp}/agent/1/hello", f"dilic/{exp}/control/end",
        f"dilic/{exp}/agent/1/status"]
    sent = 0
    while not done.is_set():
        for key in keys:
            for payload in junk(2 if "/2/" in key else 1):
                session.put(key, payload)
                sent += 1
        time.sleep(0.005)
    print(f"sent {sent} bad messages", flush=True)
