"""Console accounts, sessions and login throttling (services/console/auth.py)."""

from __future__ import annotations

import os
import stat

import pytest

from services.console.auth import (
    AccountsError,
    LoginThrottle,
    SessionStore,
    hash_password,
    load_accounts,
    set_account,
    verify_password,
)


class Clock:
    def __init__(self):
        self.t = 1000.0

    def __call__(self):
        return self.t


def test_a_password_verifies_against_its_own_hash_only():
    h = hash_password("correct horse", n=2**10)
    assert h.startswith("scrypt$1024$8$1$")
    assert verify_password("correct horse", h)
    assert not verify_password("correct horsE", h)
    assert hash_password("correct horse", n=2**10) != h  # salted
    assert not verify_password("x", None)  # unknown user: refused, at the same cost
    assert not verify_password("x", "md5$abc")
    assert not verify_password("x", "scrypt$notanumber$8$1$00$00")


def test_accounts_file_round_trip_and_mode(tmp_path):
    f = tmp_path / "accounts"
    set_account(f, "alice", "operator", "longenough1")
    set_account(f, "bob", "viewer", "longenough2")
    set_account(f, "bob", "operator", "longenough3")  # replaced, not duplicated
    accts = load_accounts(f)
    assert {a.name: a.role for a in accts.values()} == {"alice": "operator", "bob": "operator"}
    assert verify_password("longenough3", accts["bob"].password_hash)
    assert stat.S_IMODE(os.stat(f).st_mode) == 0o600
    assert "longenough" not in f.read_text()


@pytest.mark.parametrize("line, why", [
    ("alice:admin:scrypt$1$1$1$00$00", "role"),
    ("alice:operator:plaintext", "scrypt"),
    ("al ice:operator:scrypt$1$1$1$00$00", "name"),
    ("alice:operator", "name:role:hash"),
])
def test_a_bad_accounts_line_is_refused_with_its_line_number(tmp_path, line, why):
    f = tmp_path / "accounts"
    f.write_text("# comment\n\n" + line + "\n")
    with pytest.raises(AccountsError, match=f"accounts:3: .*{why}"):
        load_accounts(f)


def test_weak_or_odd_accounts_are_not_written(tmp_path):
    with pytest.raises(AccountsError, match="8 characters"):
        set_account(tmp_path / "a", "alice", "operator", "short")
    with pytest.raises(AccountsError, match="role"):
        set_account(tmp_path / "a", "alice", "root", "longenough")
    with pytest.raises(AccountsError, match="cannot read"):
        load_accounts(tmp_path / "missing")


def test_sessions_expire_by_lifetime_and_by_idleness():
    clock = Clock()
    store = SessionStore(ttl_s=100, idle_s=30, clock=clock)
    s = store.create("alice", "operator")
    assert len(s.token) >= 40 and s.csrf != s.token and s.can_ack
    for _ in range(3):  # kept alive by use...
        clock.t += 29
        assert store.get(s.token) is s
    clock.t += 14  # ...but never past its lifetime (101 s)
    assert store.get(s.token) is None
    s2 = store.create("bob", "viewer")
    clock.t += 31
    assert store.get(s2.token) is None and not s2.can_ack
    assert store.get("forged") is None and store.get(None) is None


def test_session_store_is_bounded():
    store = SessionStore(max_sessions=3)
    first = store.create("a", "viewer")
    for _ in range(3):
        store.create("a", "viewer")
    assert len(store) == 3 and store.get(first.token) is None


def test_failed_logins_are_throttled_per_address_for_the_window():
    clock = Clock()
    th = LoginThrottle(max_failures=3, window_s=60, clock=clock)
    for _ in range(3):
        assert not th.blocked("10.0.0.1")
        th.failed("10.0.0.1")
    assert th.blocked("10.0.0.1") and not th.blocked("10.0.0.2")
    clock.t += 61
    assert not th.blocked("10.0.0.1")
