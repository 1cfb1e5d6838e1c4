"""A second session with a member's credential: it opens a session with that
member's configuration and declares the member's presence token (and any other
tokens it is given: forgeries the access list must stop), until stdin closes (for
tests). Prints {"ready": true} once declared.

    python tests/twin.py CONFIG.json5 TOKEN_KEY...

Each line on stdin is a command:

    put SECONDS KEY STATE_JSON   put the state on KEY every 0.1 s for SECONDS, as the
                                 member would (the fields of an AgentState but the
                                 nonce, which a session that never saw the trial's
                                 start can only guess: a fresh random one each time);
                                 prints {"put": N} after
"""

import json
import secrets
import sys
import time

import zenoh

from dilic.protocol.codec import encode
from dilic.protocol.messages import AgentState

path, token_keys = sys.argv[1], sys.argv[2:]
with zenoh.open(zenoh.Config.from_file(path)) as session:
    tokens = [session.liveliness().declare_token(k) for k in token_keys]
    print(json.dumps({"ready": True}), flush=True)
    for line in sys.stdin:
        cmd, seconds, key, state = line.split(" ", 3)
        assert cmd == "put", cmd
        fields = json.loads(state)
        put, until = 0, time.monotonic() + float(seconds)
        while time.monotonic() < until:
            guess = {"nonce": secrets.randbits(53)} if "nonce" in AgentState.__dataclass_fields__ else {}
            session.put(key, encode(AgentState(**fields, **guess)))
            put += 1
            time.sleep(0.1)
        print(json.dumps({"put": put}), flush=True)
    for token in tokens:
        token.undeclare()
