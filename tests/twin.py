"""A second session with a member's credential: it opens a session with that
member's configuration and declares the member's presence token (and any other
tokens it is given: forgeries the access list must stop), until stdin closes (for
tests). Prints {"ready": true} once declared.

    python tests/twin.py CONFIG.json5 TOKEN_KEY...
"""

import json
import sys

import zenoh

path, token_keys = sys.argv[1], sys.argv[2:]
with zenoh.open(zenoh.Config.from_file(path)) as session:
    tokens = [session.liveliness().declare_token(k) for k in token_keys]
    print(json.dumps({"ready": True}), flush=True)
    sys.stdin.read()
    for token in tokens:
        token.undeclare()
