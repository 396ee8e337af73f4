"""Webhook signatures as a receiver checks them, and where secrets come from."""

from __future__ import annotations

import hashlib
import hmac

import pytest

from services.notify.signing import SecretError, load_secret, sign, signature_headers, verify


def test_the_signature_is_the_documented_hmac_and_verifies():
    key, body = b"k3y", b'{"alert_id":1}'
    h = signature_headers(key, body, now_s=1_766_246_400.7)
    assert h["X-Uavfuse-Timestamp"] == "1766246400"
    assert h["X-Uavfuse-Signature"] == "v1=" + hmac.new(key, b"1766246400." + body, hashlib.sha256).hexdigest()
    assert verify(key, h["X-Uavfuse-Timestamp"], h["X-Uavfuse-Signature"], body, now_s=1_766_246_410)


@pytest.mark.parametrize("what", ["body", "key", "timestamp", "old", "missing"])
def test_a_tampered_replayed_or_unsigned_request_does_not_verify(what):
    key, body, now = b"k3y", b'{"alert_id":1}', 1_766_246_400
    ts, sig = str(now), sign(key, now, body)
    if what == "body":
        body = b'{"alert_id":2}'
    elif what == "key":
        key = b"other"
    elif what == "timestamp":
        ts = str(now + 1)
    elif what == "old":
        now += 301
    elif what == "missing":
        sig = None
    assert not verify(key, ts, sig, body, now_s=now)


def test_secrets_come_from_a_file_or_the_environment_and_fail_clearly(tmp_path):
    f = tmp_path / "secret"
    f.write_text("  s3cret  \nignored\n")
    assert load_secret(str(f), None) == b"s3cret"
    assert load_secret(None, "HOOK", {"HOOK": "abc"}) == b"abc"
    (tmp_path / "empty").write_text("\n")
    for args in ((str(tmp_path / "empty"), None, {}), (str(tmp_path / "nope"), None, {}), (None, "HOOK", {})):
        with pytest.raises(SecretError):
            load_secret(*args)
