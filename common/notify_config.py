"""The site file's ``[notify]`` section: which alerts leave the site, to which sinks, how.

Strict models like the rest of the site file (:class:`common.config_checks.StrictBase`:
unknown fields, NaN/inf and numbers given as text refused; errors carry their field path,
``notify.webhooks.0.url``). :class:`common.config.SiteConfig` holds one optional field
``notify`` of type :class:`NotifyConfig`; ``uavfuse notify`` reads it.

Example::

    [notify]
    default_severity = "warning"      # alerts that carry no severity (before zones) count as this
    dead_letter = "/var/lib/uavfuse/notify-dead-letter.jsonl"

    [[notify.webhooks]]
    name = "ops-room"
    url = "https://hooks.example.org/uavfuse"
    secret_file = "/etc/uavfuse/ops-room.secret"    # or secret_env = "UAVFUSE_WEBHOOK_OPS"
    severities = ["warning", "critical"]

    [notify.mqtt]
    host = "127.0.0.1"
    port = 1883
    severities = ["info", "warning", "critical"]

Secrets (the webhook HMAC key, the MQTT password) are never written in the site file: a
``secret`` or ``password`` field is refused with that reason; name a file (mode 0600) or an
environment variable instead.
"""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import Field, model_validator

from common.config_checks import StrictBase

__all__ = ["DEFAULT_EVENTS", "SEVERITIES", "MqttSink", "NotifyConfig", "Severity", "WebhookSink"]

SEVERITIES = ("info", "warning", "critical")  # lowest first
Severity = Literal["info", "warning", "critical"]
EventName = Annotated[str, Field(pattern=r"^[a-z_]{1,32}$")]
Ident = Annotated[str, Field(pattern=r"^[A-Za-z0-9_-]{1,32}$")]
# events delivered when a sink names none: everything but the periodic `update` (one per track
# per second: a position feed, not a notification): new, lost, zone_*, ack, escalate
DEFAULT_EVENTS = None
_IN_CLEAR = {"secret": "secret_file or secret_env", "password": "password_file or password_env"}


def _refuse_secrets_in_clear(data: object) -> object:
    if isinstance(data, dict):
        for name, use in _IN_CLEAR.items():
            if name in data:
                raise ValueError(f"'{name}' may not be written in the site file in clear: use {use} "
                                 "(a file readable only by the service, or an environment variable)")
    return data


class _Sink(StrictBase):
    """What every sink shares: its name, which severities and events it gets, its queue."""

    name: Ident
    severities: Annotated[list[Severity], Field(min_length=1)] = Field(
        ["warning", "critical"], description="alert severities this sink gets")
    events: Annotated[list[EventName], Field(min_length=1)] | None = Field(
        DEFAULT_EVENTS, description="alert events this sink gets (default: every event but 'update')")
    queue_capacity: int = Field(1000, ge=1, le=1_000_000,
                                description="notifications waiting for this sink; more go to the dead letter")

    @model_validator(mode="before")
    @classmethod
    def _secrets(cls, data):
        return _refuse_secrets_in_clear(data)

    @model_validator(mode="after")
    def _known_events(self) -> _Sink:
        from common.messages import (
            ALERT_EVENTS,  # the wire's alert events (messages imports no config)
        )

        unknown = [e for e in self.events or () if e not in ALERT_EVENTS]
        if unknown:
            raise ValueError(f"events: {unknown} not among the alert events {list(ALERT_EVENTS)}")
        return self

    def wants(self, severity: str, event: str) -> bool:
        """Whether an alert of this severity and event goes to this sink."""
        if severity not in self.severities:
            return False
        return event != "update" if self.events is None else event in self.events


class WebhookSink(_Sink):
    """HTTP POST of each alert as JSON, HMAC-SHA256 signed (``services/notify/signing.py``)."""

    url: str = Field(pattern=r"^https?://[^\s/?#]+[^\s]*$", description="http:// or https:// URL to POST to")
    secret_file: str | None = Field(None, description="file holding the HMAC key (its first line)")
    secret_env: Annotated[str, Field(pattern=r"^[A-Za-z_][A-Za-z0-9_]*$")] | None = Field(
        None, description="environment variable holding the HMAC key")
    ca_file: str | None = Field(None, description="CA bundle for an https URL (default: the system's)")
    cert_file: str | None = Field(None, description="client certificate for a receiver that wants mutual TLS")
    key_file: str | None = Field(None, description="its private key")
    timeout_s: float = Field(5.0, gt=0, le=120, description="per attempt: connect + response, seconds")
    max_attempts: int = Field(6, ge=1, le=100, description="attempts before the dead letter")
    backoff_initial_s: float = Field(0.5, gt=0, le=600, description="first retry delay, seconds (doubles)")
    backoff_max_s: float = Field(30.0, gt=0, le=3600, description="longest retry delay, seconds")

    @model_validator(mode="after")
    def _one_secret(self) -> WebhookSink:
        if (self.secret_file is None) == (self.secret_env is None):
            raise ValueError("give exactly one of secret_file or secret_env (the HMAC key)")
        if self.backoff_max_s < self.backoff_initial_s:
            raise ValueError("backoff_max_s must be at least backoff_initial_s")
        if (self.cert_file is None) != (self.key_file is None):
            raise ValueError("give both cert_file and key_file, or neither")
        if self.cert_file and not self.url.startswith("https://"):
            raise ValueError("a client certificate needs an https:// url")
        return self


class MqttSink(_Sink):
    """An MQTT broker: alerts on ``<prefix>/<site>/alerts/<severity>/<zone>`` (QoS 1) and the
    last state of each track retained on ``<prefix>/<site>/tracks/<track_id>`` (cleared on lost)."""

    name: Ident = "mqtt"
    severities: Annotated[list[Severity], Field(min_length=1)] = Field(["info", "warning", "critical"])
    queue_capacity: int = Field(10_000, ge=1, le=1_000_000)
    host: str = Field(pattern=r"^[A-Za-z0-9.:_-]{1,253}$", description="broker host name or address")
    port: int = Field(1883, ge=1, le=65535)
    client_id: Annotated[str, Field(pattern=r"^[A-Za-z0-9_-]{1,64}$")] | None = Field(
        None, description="MQTT client id (default uavfuse-notify-<site>)")
    topic_prefix: Annotated[str, Field(pattern=r"^[A-Za-z0-9_-]{1,64}$")] = "uavfuse"
    username: str | None = None
    password_file: str | None = None
    password_env: Annotated[str, Field(pattern=r"^[A-Za-z_][A-Za-z0-9_]*$")] | None = None
    ca_file: str | None = Field(None, description="CA bundle: connect with TLS")
    cert_file: str | None = Field(None, description="client certificate (mutual TLS)")
    key_file: str | None = Field(None, description="its private key")
    keepalive_s: int = Field(30, ge=5, le=3600)
    retain_tracks: bool = Field(True, description="retain each track's last state (cleared on lost)")
    deliver_within_s: float = Field(60.0, gt=0, le=86400,
                                    description="a notification not acknowledged (PUBACK) this long after it arrived goes to the dead letter")

    @model_validator(mode="after")
    def _auth(self) -> MqttSink:
        if self.password_file is not None and self.password_env is not None:
            raise ValueError("give at most one of password_file or password_env")
        if (self.password_file or self.password_env) and not self.username:
            raise ValueError("a password needs a username")
        if (self.cert_file is None) != (self.key_file is None):
            raise ValueError("give both cert_file and key_file, or neither")
        if self.cert_file and not self.ca_file:
            raise ValueError("a client certificate needs ca_file (TLS)")
        return self


class NotifyConfig(StrictBase):
    """``[notify]``: notifications out of the site (``uavfuse notify``)."""

    default_severity: Severity = Field(
        "warning", description="severity of an alert that carries none (alerts before zones and rules)")
    dead_letter: str = Field("notify-dead-letter.jsonl",
                             description="JSON-lines file of notifications that could not be delivered "
                                         "(relative paths: the service's working directory)")
    catch_up_s: float = Field(600.0, ge=0, le=7 * 86400,
                              description="at start, alerts published while the service was down (after the last it "
                                          "saw, at most this long ago) are fetched from fusion's history; 0: none")
    webhooks: Annotated[list[WebhookSink], Field(max_length=64)] = Field([])
    mqtt: MqttSink | None = None

    @model_validator(mode="after")
    def _unique_names(self) -> NotifyConfig:
        names = [w.name for w in self.webhooks] + ([self.mqtt.name] if self.mqtt else [])
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise ValueError(f"sink names must be unique: {dup} given twice")
        return self

    def sinks(self) -> list[_Sink]:
        return [*self.webhooks, *([self.mqtt] if self.mqtt else [])]
