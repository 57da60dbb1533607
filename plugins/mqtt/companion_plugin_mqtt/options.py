"""The MQTT options (``[sinks.mqtt]``), and the broker connection they describe.

Secrets are never options: the password comes from a file (``password_file``, e.g. a systemd
credential) or from an environment variable (``password_env``) that the options only name, so
the effective configuration (`companion config show`, every sidecar's ``configuration``) holds
paths and names, never a secret.
"""

from __future__ import annotations

import os
import re
from pathlib import Path
from typing import TYPE_CHECKING, Annotated

from pydantic import BaseModel, ByteSize, ConfigDict, Field, field_validator, model_validator

if TYPE_CHECKING:
    import ssl

TOPIC_WORD = re.compile(r"^[A-Za-z0-9_.-]+$")
"""What a vehicle id may be: one topic level, no wildcard, no separator, nothing to quote."""

PREFIX = re.compile(r"^[A-Za-z0-9_.-]+(/[A-Za-z0-9_.-]+)*$")

Seconds = Annotated[float, Field(gt=0)]


class BrokerOptions(BaseModel):
    """Where the broker is and how to prove who we are; shared by the sink and the mirror."""

    model_config = ConfigDict(extra="forbid", validate_default=True)

    host: str = Field(description="Broker host name or address")
    port: Annotated[int, Field(ge=1, le=65535)] | None = Field(
        None, description="Broker port; default 1883, or 8883 with TLS")
    tls: bool | None = Field(
        None, description="Use TLS; default: on when ca_file or client_cert is given or the "
        "port is 8883. The broker's certificate is always verified (system CAs without ca_file)")
    ca_file: Path | None = Field(
        None, description="CA certificate(s) (PEM) the broker's certificate must chain to")
    tls_insecure: bool = Field(
        False, description="Do not check that the certificate names the host (the chain is "
        "still verified): only for a broker reached by an address its certificate lacks")
    client_cert: Path | None = Field(None, description="Client certificate (PEM)")
    client_key: Path | None = Field(
        None, description="Client certificate's private key (PEM); default: in client_cert")
    client_key_password_file: Path | None = Field(
        None, description="File holding the private key's passphrase, if it has one")
    username: str | None = Field(None, description="User name")
    password_file: Path | None = Field(
        None, description="File holding the password (its first line), e.g. a systemd "
        "credential under $CREDENTIALS_DIRECTORY")
    password_env: str | None = Field(
        None, description="Name of an environment variable holding the password")
    keepalive: Annotated[int, Field(ge=5, le=3600)] = Field(
        30, description="Seconds between keep-alive pings; a dead link is noticed after 1.5x")
    client_id: str | None = Field(
        None, description="MQTT client id; default companion-<vehicle> (mirror: "
        "companion-mirror-<host name>)")
    reconnect_min: Seconds = Field(1.0, description="First wait before reconnecting, seconds")
    reconnect_max: Seconds = Field(60.0, description="Longest wait between reconnects, seconds")

    @field_validator("host")
    @classmethod
    def _host(cls, value: str) -> str:
        if not value.strip() or any(c.isspace() for c in value.strip()):
            raise ValueError("give the broker's host name or address, e.g. broker.example.net")
        return value.strip()

    @field_validator("password_env")
    @classmethod
    def _env_name(cls, value: str | None) -> str | None:
        if value is not None and not re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]*", value):
            raise ValueError("the name of an environment variable, e.g. COMPANION_MQTT_PASSWORD "
                             "(the password itself never goes into the configuration)")
        return value

    @model_validator(mode="after")
    def _consistent(self) -> BrokerOptions:
        if self.password_file is not None and self.password_env is not None:
            raise ValueError("give password_file or password_env, not both")
        if (self.password_file or self.password_env) and not self.username:
            raise ValueError("a password needs a username")
        if self.client_key is not None and self.client_cert is None:
            raise ValueError("client_key needs client_cert")
        if self.tls is False and (self.ca_file or self.client_cert):
            raise ValueError("ca_file and client_cert need TLS: remove tls = false")
        if self.reconnect_max < self.reconnect_min:
            raise ValueError(f"reconnect_max ({self.reconnect_max}) must be at least "
                             f"reconnect_min ({self.reconnect_min})")
        return self

    # --- what the options mean ------------------------------------------------------------------

    @property
    def use_tls(self) -> bool:
        if self.tls is not None:
            return self.tls
        return bool(self.ca_file or self.client_cert or self.port == 8883)

    @property
    def effective_port(self) -> int:
        return self.port if self.port is not None else (8883 if self.use_tls else 1883)

    @property
    def where(self) -> str:
        return f"{'mqtts' if self.use_tls else 'mqtt'}://{self.host}:{self.effective_port}"

    def password(self) -> str | None:
        """The password, read now (so a rotated secret is picked up at the next connect).

        Raises OSError naming the file or variable when it cannot be read.
        """
        if self.password_file is not None:
            try:
                text = self.password_file.read_text(encoding="utf-8")
            except OSError as exc:
                raise OSError(f"cannot read password_file {self.password_file}: "
                              f"{exc.strerror or exc}") from None
            return text.splitlines()[0] if text else ""
        if self.password_env is not None:
            value = os.environ.get(self.password_env)
            if value is None:
                raise OSError(f"the environment variable {self.password_env} (password_env) "
                              "is not set")
            return value
        return None

    def tls_context(self) -> ssl.SSLContext | None:
        """The TLS context: the broker's chain and host name verified unless told otherwise."""
        if not self.use_tls:
            return None
        import ssl  # only for a broker spoken to over TLS (not in every `companion log`)

        context = ssl.create_default_context(
            cafile=str(self.ca_file) if self.ca_file is not None else None)
        context.check_hostname = not self.tls_insecure
        context.verify_mode = ssl.CERT_REQUIRED
        if self.client_cert is not None:
            passphrase = None
            if self.client_key_password_file is not None:
                passphrase = self.client_key_password_file.read_text(
                    encoding="utf-8").splitlines()[0]
            context.load_cert_chain(
                str(self.client_cert),
                str(self.client_key) if self.client_key is not None else None,
                password=passphrase)
        return context


class MqttOptions(BrokerOptions):
    """``[sinks.mqtt]``: the broker, the topics and how fast to publish."""

    vehicle: str | None = Field(
        None, description="This vehicle's id in the topics; default: a stable id derived "
        "from the computer's machine id (see docs/mqtt.md), never the host name alone")
    prefix: str = Field("companion", description="First topic level(s)")
    batch_interval: Annotated[float, Field(ge=0, le=60)] = Field(
        1.0, description="Seconds between messages of live rows (0: a message per row)")
    batch_rows: Annotated[int, Field(ge=1, le=10_000)] = Field(
        100, description="Most rows in one message")
    batch_bytes: ByteSize = Field(
        ByteSize(65536), description="Most bytes of rows in one message (a row longer than "
        "this goes alone)")
    catchup_rate: Annotated[float, Field(ge=0)] = Field(
        200.0, description="Rows per second the backlog is sent at, on top of the live rows "
        "(which always go first); 0: as fast as the broker takes them")
    max_inflight: Annotated[int, Field(ge=1, le=1000)] = Field(
        16, description="Messages sent but not yet acknowledged, at most")
    backfill: bool = Field(
        True, description="At the first start, also send the logs already in the directory "
        "(false: only logs started from now on)")

    @field_validator("vehicle")
    @classmethod
    def _vehicle(cls, value: str | None) -> str | None:
        if value is not None and (not TOPIC_WORD.fullmatch(value) or value in (".", "..")):
            raise ValueError("letters, digits, '_', '.' and '-' only (it is one topic level, and "
                             "a folder name on the ground: not '.' or '..')")
        return value

    @field_validator("prefix")
    @classmethod
    def _prefix(cls, value: str) -> str:
        if not PREFIX.fullmatch(value):
            raise ValueError("topic levels of letters, digits, '_', '.', '-' joined by '/', "
                             "no wildcard, no leading or trailing '/'")
        return value

