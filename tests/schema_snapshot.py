"""The wire schema of every message kind, fingerprinted per protocol version.

``tests/protocol_schemas.json`` records, for each protocol version, the sha256 of
the JSON schemas of all message kinds. ``tests/test_protocol.py`` fails when the
schema of the current ``PROTOCOL_VERSION`` is not the one recorded for it: a change
of any message must come with a new version, because agents of two versions would
otherwise misread each other. After bumping the version, record it with

    .venv/bin/python -m tests.schema_snapshot

which refuses to change the fingerprint of a version already recorded.
"""

from __future__ import annotations

import hashlib
import json
import sys
from pathlib import Path

import dataclasses

from dilic.protocol import messages
from dilic.protocol.messages import PROTOCOL_VERSION

FILE = Path(__file__).with_name("protocol_schemas.json")


def schema() -> dict:
    """Every message dataclass of the protocol (the kinds and the slices inside them):
    its fields' names, types and defaults; and the signal schema they carry."""
    out = {}
    for name, cls in sorted(vars(messages).items()):
        if isinstance(cls, type) and dataclasses.is_dataclass(cls) and cls.__module__ == messages.__name__:
            out[name] = [[f.name, str(f.type), repr(f.default) if f.default is not dataclasses.MISSING else
                          (repr(f.default_factory()) if f.default_factory is not dataclasses.MISSING else None)]
                         for f in dataclasses.fields(cls)]
    out["Signal"] = messages.Signal.model_json_schema()
    return out


def fingerprint() -> str:
    return hashlib.sha256(json.dumps(schema(), sort_keys=True).encode()).hexdigest()


def recorded() -> dict[str, str]:
    return json.loads(FILE.read_text()) if FILE.exists() else {}


def main() -> int:
    known, now, v = recorded(), fingerprint(), str(PROTOCOL_VERSION)
    if v in known and known[v] != now:
        print(f"protocol {v} is recorded with another schema: the messages changed, so bump PROTOCOL_VERSION "
              f"(protocol/messages.py) and run this again", file=sys.stderr)
        return 1
    known[v] = now
    FILE.write_text(json.dumps(dict(sorted(known.items(), key=lambda kv: int(kv[0]))), indent=2) + "\n")
    print(f"protocol {v}: {now}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
