"""The site file's [notify] section: strict, with field paths, and no secret in clear."""

from __future__ import annotations

import tomllib

import pytest

from common.config import ConfigError, load_toml, validate_site
from common.notify_config import NotifyConfig, WebhookSink
from tests.conftest import SITES


def _site(notify: dict):
    data = load_toml(SITES / "demo.toml")
    data["notify"] = notify
    return validate_site(data, "site.toml")


def _problems(notify: dict) -> dict[str, str]:
    with pytest.raises(ConfigError) as exc:
        _site(notify)
    return dict(exc.value.problems)


def test_a_site_without_notify_still_loads_and_one_with_it_gives_the_sinks():
    from tests.integration.notify_support import demo_without_notify

    assert validate_site(tomllib.loads(demo_without_notify())).notify is None
    demo = validate_site(load_toml(SITES / "demo.toml")).notify  # the demo's example: one webhook
    assert [(s.name, s.severities) for s in demo.sinks()] == [("ops-room", ["warning", "critical"])]
    site = _site({"default_severity": "info", "webhooks": [{"name": "ops", "url": "https://h.example/x",
                                                             "secret_env": "K", "severities": ["critical"]}],
                  "mqtt": {"host": "127.0.0.1"}})
    assert site.notify.default_severity == "info"
    assert [s.name for s in site.notify.sinks()] == ["ops", "mqtt"]
    assert site.notify.mqtt.severities == ["info", "warning", "critical"]


def test_a_secret_in_clear_is_refused_with_its_path_and_what_to_do():
    p = _problems({"webhooks": [{"name": "a", "url": "http://h/x", "secret": "hunter2"}],
                   "mqtt": {"host": "h", "username": "u", "password": "p"}})
    assert "secret_file or secret_env" in p["notify.webhooks.0"]
    assert "password_file or password_env" in p["notify.mqtt"]
    assert "hunter2" not in str(p)


def test_every_bad_field_is_named_by_its_path():
    p = _problems({"webhooks": [{"name": "a", "url": "ftp://h/x", "secret_env": "K"},
                                {"name": "b", "url": "http://h/x", "secret_env": "K", "severities": ["loud"],
                                 "timeout_s": "5"}],
                   "mqtt": {"host": "h", "port": 0}, "default_severity": "urgent"})
    assert "notify.webhooks.0.url" in p
    assert "notify.webhooks.1.severities.0" in p
    assert "no coercion" in p["notify.webhooks.1.timeout_s"]
    assert "notify.mqtt.port" in p
    assert "notify.default_severity" in p


def test_a_webhook_needs_exactly_one_secret_source_and_names_are_unique():
    p = _problems({"webhooks": [{"name": "a", "url": "http://h/x"}]})
    assert "exactly one of secret_file or secret_env" in p["notify.webhooks.0"]
    p = _problems({"webhooks": [{"name": "a", "url": "http://h/x", "secret_env": "K"}], "mqtt": {"host": "h", "name": "a"}})
    assert "unique" in p["notify"]


def test_default_events_are_every_event_but_the_periodic_update():
    w = WebhookSink(name="a", url="http://h/x", secret_env="K", severities=["warning"])
    assert w.wants("warning", "new") and w.wants("warning", "lost") and w.wants("warning", "zone_enter")
    assert not w.wants("warning", "update")
    assert not w.wants("info", "new")
    w = WebhookSink(name="a", url="http://h/x", secret_env="K", severities=["warning"], events=["update"])
    assert w.wants("warning", "update") and not w.wants("warning", "new")
    assert NotifyConfig().sinks() == []


def test_events_must_be_alert_events():
    p = _problems({"webhooks": [{"name": "a", "url": "http://h/x", "secret_env": "K", "events": ["new", "landed"]}]})
    assert "landed" in p["notify.webhooks.0"]
