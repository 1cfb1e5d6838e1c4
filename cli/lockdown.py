"""`dilic lockdown`: the session configurations of a team that no one else can join."""

from __future__ import annotations

import json
import os
import secrets
from pathlib import Path
from typing import Annotated, Optional

import typer

from dilic.protocol import access

from .common import ConfigArg, SetOpt, console, err_console, fail, load_experiment

app = typer.Typer()


def _write(path: Path, data: dict | str, secret: bool) -> None:
    text = data if isinstance(data, str) else json.dumps(data, indent=2) + "\n"
    # a file holding a password is readable by its owner only, from its first byte
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600 if secret else 0o644)
    with os.fdopen(fd, "w") as f:
        f.write(text)


@app.command()
def lockdown(
    config: ConfigArg = None, set_: SetOpt = None,
    out: Annotated[Path, typer.Option("--out", "-o", help="Folder for the configurations (must not hold any yet).")] = Path("lockdown"),
    endpoint: Annotated[str, typer.Option("--endpoint", help="Where every process reaches the router, e.g. tls/hub.lab:7447.")] = "tls/localhost:7447",
    listen: Annotated[Optional[str], typer.Option("--listen", help="Where the router listens; default: the endpoint itself (only that address: give tls/0.0.0.0:PORT for every interface).")] = None,
    certs: Annotated[Optional[Path], typer.Option("--certs", help="Folder with ca.pem and NAME.pem/NAME.key per process (deploy/secure/make-test-ca.sh makes one).")] = None,
    certs_at: Annotated[Optional[str], typer.Option("--certs-at", help="Where the certificates (and the router's credentials.txt) will be on the hosts, e.g. /etc/dilic/certs; default: --certs (and --out).")] = None,
    auth: Annotated[str, typer.Option("--auth", help="mtls: per-process certificates; password: user names and passwords; both.")] = "mtls",
    insecure_transport: Annotated[bool, typer.Option(
        "--insecure-transport", help="Allow --auth password over a tcp/ endpoint: it authenticates, but anyone on "
                                     "the path can read and change every number of the run.")] = False,
) -> None:
    """Write a router configuration holding the team's access-control list, and one
    client configuration per process (coordinator, each agent, an operator)."""
    exp = load_experiment(config, set_, None, None, None)
    if auth not in access.AUTH_MODES:
        fail(f"--auth {auth}: give one of {', '.join(access.AUTH_MODES)}")
    scheme, _, address = endpoint.partition("/")
    host, _, port = address.rpartition(":")
    if not (scheme and host and port.isdigit()):
        fail(f"--endpoint {endpoint}: give PROTOCOL/HOST:PORT, e.g. tls/hub.lab:7447")
    tls_link = scheme in ("tls", "quic")
    if auth in ("mtls", "both") and not tls_link:
        fail(f"--auth {auth} needs a tls/ endpoint, not {endpoint}; or use --auth password")
    if not tls_link:
        if not insecure_transport:
            fail(f"--auth password over {endpoint} has no integrity: anyone on the path reads the slices (the "
                 f"leader's reference) and can change every number of the run unseen; use a tls/ endpoint with "
                 f"--certs (with --auth password or mtls), or pass --insecure-transport to accept that")
        err_console.print(f"warning: {endpoint} is plain {scheme}: the passwords keep strangers out, but anyone on "
                          f"the path can read and change the team's numbers (--insecure-transport)", highlight=False)
    roles = access.team_roles(exp.name, {a.id: [j for j, _ in exp.graph.neighbours(a.id)] for a in exp.agents})
    names = [r.name for r in roles]
    cert_dir = None
    if tls_link:
        if certs is None:
            fail(f"a {scheme}/ endpoint needs --certs DIR with ca.pem and the certificates; "
                 f"make a test set with deploy/secure/make-test-ca.sh DIR router {' '.join(names)}")
        cert_dir = Path(certs_at) if certs_at else certs.resolve()
        needed = ["ca.pem", "router.pem", "router.key"]
        if auth != "password":
            needed += [f"{n}.{ext}" for n in names for ext in ("pem", "key")]
        missing = [f for f in needed if not (certs / f).is_file()]
        if missing:
            fail(f"{certs}: missing {', '.join(missing)}; make them with "
                 f"deploy/secure/make-test-ca.sh {certs} router {' '.join(names)}")
    if out.exists() and any(out.iterdir()):
        fail(f"{out} is not empty; give another --out (its configurations may hold passwords: never overwritten)")
    out.mkdir(parents=True, exist_ok=True)

    passwords = {n: secrets.token_urlsafe(18) for n in names} if auth in ("password", "both") else {}

    def tls(name: str | None) -> dict | None:
        if cert_dir is None:
            return None
        d = {"root_ca_certificate": str(cert_dir / "ca.pem"), "enable_mtls": auth != "password"}
        if name is None:  # the router
            d.update(listen_certificate=str(cert_dir / "router.pem"), listen_private_key=str(cert_dir / "router.key"))
        else:
            d["verify_name_on_connect"] = True
            if auth != "password":
                d.update(connect_certificate=str(cert_dir / f"{name}.pem"), connect_private_key=str(cert_dir / f"{name}.key"))
        return d

    acl = access.access_control(exp.name, roles, auth)
    credentials = None
    if passwords:
        # on the router host it sits with the certificates (--certs-at), else here
        credentials = str(Path(certs_at) / "credentials.txt" if certs_at else (out / "credentials.txt").resolve())
        _write(out / "credentials.txt", "".join(f"{n}:{p}\n" for n, p in passwords.items()), secret=True)
    _write(out / "router.json5", access.router_config(
        listen=[listen or endpoint], acl=acl, tls=tls(None), credentials_file=credentials),
        secret=False)
    for name in names:
        _write(out / f"{name}.json5", access.client_config(
            connect=[endpoint], tls=tls(name), user=name if passwords else None, password=passwords.get(name)),
            secret=bool(passwords))
    console.print(f"wrote {out}/: router.json5 and {', '.join(f'{n}.json5' for n in names)}"
                  + (" and credentials.txt (readable by you only)" if passwords else ""))
    console.print(f"  router:      dilic router --zenoh-config {out}/router.json5")
    console.print(f"  coordinator: dilic coordinator --zenoh-config {out}/coordinator.json5")
    console.print(f"  agent I:     dilic agent --id I --experiment {exp.name} --zenoh-config {out}/agent-I.json5")
    console.print(f"  operator:    dilic status --experiment {exp.name} --zenoh-config {out}/operator.json5")
