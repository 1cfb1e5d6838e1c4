"""The `dilic` command."""

from __future__ import annotations

import typer

from . import config, export, lockdown, network, simulate, sweep

app = typer.Typer(
    help="Distributed iterative learning impedance control for a team of robot manipulators.",
    no_args_is_help=True, add_completion=False, pretty_exceptions_enable=False,
)


def _version(value: bool) -> None:
    if value:
        from importlib.metadata import version

        from dilic.protocol.messages import PROTOCOL_VERSION

        typer.echo(f"dilic {version('dilic')} (protocol {PROTOCOL_VERSION})")
        raise typer.Exit()


@app.callback()
def _main(version: bool = typer.Option(False, "--version", callback=_version, is_eager=True,
                                       help="Print the version and the protocol version, and exit.")) -> None:
    """Distributed iterative learning impedance control for a team of robot manipulators."""


app.add_typer(config.app, name="config")
app.registered_commands += simulate.app.registered_commands + network.app.registered_commands
app.registered_commands += lockdown.app.registered_commands + sweep.app.registered_commands
app.registered_commands += export.app.registered_commands


if __name__ == "__main__":
    app()
