"""`companion fleet mirror`: the ground side, added to the `companion` command by this plugin
(entry point ``fleet`` in the ``companion.commands`` group)."""

from __future__ import annotations

import logging
import signal
import sys
import threading
from pathlib import Path
from types import FrameType
from typing import Annotated

import typer

app = typer.Typer(help="The ground side of a fleet: what the vehicles publish over MQTT.",
                  no_args_is_help=True)

EXIT_ERROR = 1
EXIT_USAGE = 2


def split_broker(text: str) -> tuple[str, int | None]:
    """``host``, ``host:port`` or ``[v6-address]:port``."""
    if text.startswith("["):
        host, _, rest = text[1:].partition("]")
        return host, int(rest[1:]) if rest.startswith(":") else None
    if text.count(":") == 1:
        host, port = text.split(":")
        if not port.isdigit():
            raise typer.BadParameter(f"{text!r}: the port must be a number, e.g. {host}:1883")
        return host, int(port)
    return text, None


@app.command("mirror")
def mirror(
    directory: Annotated[Path, typer.Argument(help="Where to rebuild the logs: DIR/<vehicle>/")],
    broker: Annotated[str, typer.Option("--broker", help="HOST or HOST:PORT of the broker")],
    prefix: Annotated[str, typer.Option(help="First topic level(s) of the vehicles")] = "companion",
    username: Annotated[str | None, typer.Option(help="User name")] = None,
    password_file: Annotated[Path | None, typer.Option(
        help="File holding the password (its first line)")] = None,
    password_env: Annotated[str | None, typer.Option(
        help="Environment variable holding the password")] = None,
    tls: Annotated[bool | None, typer.Option(
        "--tls/--no-tls", help="TLS (default: on with --ca-file or --cert, or port 8883)")] = None,
    ca_file: Annotated[Path | None, typer.Option(help="CA certificate(s) of the broker")] = None,
    cert: Annotated[Path | None, typer.Option(help="Client certificate (PEM)")] = None,
    key: Annotated[Path | None, typer.Option(help="Client certificate's key (PEM)")] = None,
    client_id: Annotated[str | None, typer.Option(
        help="MQTT client id; keep it the same across restarts (default: "
        "companion-mirror-<host name>)")] = None,
    session_expiry: Annotated[int, typer.Option(
        help="Seconds the broker keeps messages for a stopped mirror")] = 30 * 86400,
    verbose: Annotated[bool, typer.Option("--verbose", "-v", help="Debug logging")] = False,
) -> None:
    """Subscribe to the vehicles' logs and rebuild each one (CSV and sidecar) byte for byte."""
    from pydantic import ValidationError

    from companion_plugin_mqtt.mirror import Mirror
    from companion_plugin_mqtt.options import BrokerOptions

    host, port = split_broker(broker)
    try:
        options = BrokerOptions(host=host, port=port, username=username,
                                password_file=password_file, password_env=password_env,
                                tls=tls, ca_file=ca_file, client_cert=cert, client_key=key)
    except ValidationError as exc:
        problems = "; ".join(f"{'.'.join(map(str, e['loc'])) or 'options'}: "
                             f"{e['msg'].removeprefix('Value error, ')}" for e in exc.errors())
        typer.echo(f"error: {problems}", err=True)
        raise typer.Exit(EXIT_USAGE) from None
    logging.basicConfig(level=logging.DEBUG if verbose else logging.INFO, stream=sys.stderr,
                        format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    try:
        runner = Mirror(directory, options, prefix=prefix, client_id=client_id,
                        session_expiry=session_expiry)
        runner.start()
    except (OSError, ValueError) as exc:
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(EXIT_ERROR) from None
    stop = threading.Event()

    def handler(signum: int, frame: FrameType | None) -> None:
        stop.set()

    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, handler)
    try:
        stop.wait()
    finally:
        runner.stop()
        stats = runner.stats
        logging.getLogger("companion.mirror").info(
            "stopped: %d messages, %d rows written, %d duplicates dropped, %d logs completed",
            stats.messages, stats.rows, stats.duplicates, stats.completed)
