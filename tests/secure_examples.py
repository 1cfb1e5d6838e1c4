"""Rewrite deploy/secure/<auth>/ as `dilic lockdown` writes it for the paper's team,
passwords replaced by placeholders (tests/test_deploy.py checks they match):

    .venv/bin/python -m tests.secure_examples
"""

from __future__ import annotations

import re
import tempfile
from pathlib import Path

SECURE = Path(__file__).parent.parent / "deploy" / "secure"
NAMES = ("router", "coordinator", "operator", "agent-1", "agent-2")


def placeholders(name: str, text: str) -> str:
    if name == "credentials.txt":
        return re.sub(r"([\w-]+):[\w-]+\n", r"\1:example-\1-make-your-own\n", text)
    if "usrpwd" in text:
        return re.sub(r'"user": "([\w-]+)",(\s+)"password": "[^"]*"',
                      r'"user": "\1",\2"password": "example-\1-make-your-own"', text)
    return text


def lockdown(auth: str, tmp: Path) -> Path:
    from typer.testing import CliRunner

    from dilic.cli.main import app

    from .conftest import make_test_ca

    if not (tmp / "certs").exists():
        make_test_ca(tmp / "certs", *NAMES)
    out = tmp / auth
    result = CliRunner().invoke(app, ["lockdown", "--out", str(out), "--auth", auth, "--certs", str(tmp / "certs"),
                                      "--certs-at", "/etc/dilic/certs", "--endpoint", "tls/hub.lab:7447"])
    assert result.exit_code == 0, result.output
    return out


if __name__ == "__main__":
    with tempfile.TemporaryDirectory() as d:
        for auth in ("mtls", "password"):
            out = lockdown(auth, Path(d))
            for f in sorted(out.iterdir()):
                (SECURE / auth / f.name).write_text(placeholders(f.name, f.read_text()))
                print(SECURE / auth / f.name)
