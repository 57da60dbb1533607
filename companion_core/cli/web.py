"""`companion web`: the live page and the flights, served to a browser on the vehicle's network.

    companion web                                   # http://127.0.0.1:8080/ (this computer only)
    companion web --host 0.0.0.0 --password-file /etc/companion/web-password
    companion web --log-dir ~/logs --port 0             # a free port, printed at start

It only reads: the log directory (``--log-dir``, else ``log.directory`` of the configuration) and
the status file `companion log` publishes (``--status-file``, else the first that exists of
/run/companion/status.json and this user's own). Needs the web extra (``pip install
'companion-core[web]'``).

Exit status: 0 after a clean stop (SIGINT or SIGTERM); 1 when it cannot serve (the web extra
is missing, the address cannot be bound); 2 for a usage error (no password for a network
address, an unreadable password file, a bad configuration).
"""

from __future__ import annotations

import importlib.util
import logging
from pathlib import Path
from typing import Annotated

import typer

from companion_core.cli.common import EXIT_ERROR, EXIT_USAGE, VerboseOption, fail
from companion_core.cli.logs import OLD_NAMES, ConfigOption, DirOption, log_directory

log = logging.getLogger("companion.web")


def _status_file(given: Path | None) -> Path:
    from companion_core.status.channel import status_file_candidates

    if given is not None:
        return given.expanduser()
    candidates = status_file_candidates()
    return next((c for c in candidates if c.exists()), candidates[-1])


@OLD_NAMES
def web_command(
    directory: DirOption = None,
    config: ConfigOption = None,
    host: Annotated[str, typer.Option(
        "--host", help="Address to listen on: 127.0.0.1 (this computer only), 0.0.0.0 or :: "
        "(every network: needs a password), or one interface's address")] = "127.0.0.1",
    port: Annotated[int, typer.Option("--port", help="TCP port (0: any free one)")] = 8080,
    password_file: Annotated[Path | None, typer.Option(
        "--password-file", help="File whose first line is the password (default: the "
        "systemd credential web-password, then $COMPANION_WEB_PASSWORD)")] = None,
    status_file: Annotated[Path | None, typer.Option(
        "--status-file", help="The status file of `companion log` (default: "
        "/run/companion/status.json if it exists, else this user's)")] = None,
    verbose: VerboseOption = False,
) -> None:
    """Serve the live page and the flights (read-only) to a browser."""
    if importlib.util.find_spec("starlette") is None or importlib.util.find_spec(
            "uvicorn") is None:
        fail("`companion web` needs Starlette and uvicorn, which are not installed in this "
             "environment: pip install 'companion-core[web]'", EXIT_ERROR)
    from companion_core.cli.log import setup_logging
    from companion_core.web.server import bind, serve, url_of
    from companion_core.web.settings import (
        WebSettings,
        WebSettingsError,
        find_password,
        world_readable,
    )

    where = log_directory(directory, config)
    try:
        password, origin = find_password(password_file)
        settings = WebSettings(log_directory=where, status_file=_status_file(status_file),
                               host=host, port=port, password=password)
        settings.check()
    except WebSettingsError as exc:
        fail(str(exc), EXIT_USAGE)
    try:
        sock = bind(host, port)
    except OSError as exc:
        fail(f"cannot listen on {host} port {port}: {exc.strerror or exc}; choose another "
             "--port, or stop what uses it", EXIT_ERROR)
    handler = setup_logging(verbose, None)
    try:
        if password_file is not None and world_readable(password_file):
            log.warning("the password file %s is readable by every user: chmod 600 it",
                        password_file)
        log.info("serving %s (logs %s, status %s)%s", url_of(sock), settings.log_directory,
                 settings.status_file, f", password from {origin}" if password else
                 ", no password (loopback only)")
        serve(settings, sock)
    finally:
        sock.close()
        logging.getLogger().removeHandler(handler)
