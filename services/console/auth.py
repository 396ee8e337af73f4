"""Who may use the console: operator accounts, expiring sessions, CSRF tokens, login throttling.

Accounts live in a text file, one per line ``name:role:scrypt$N$r$p$salt_hex$hash_hex`` (``#``
comments), written by ``uavfuse console passwd``; passwords are hashed with
:func:`hashlib.scrypt` (N = 2**14, r = 8, p = 1, 16-byte salt, 32-byte key) and compared in
constant time. Roles: ``viewer`` (sees everything) and ``operator`` (also acknowledges).

Sessions are random 256-bit tokens held in memory (a restart logs everyone out), each with
an absolute lifetime (``ttl_s``) and an idle timeout (``idle_s``); each carries its own CSRF
token, which every state-changing request must echo in ``X-CSRF-Token``. Failed logins are
throttled per client address (``max_failures`` in ``window_s``, then refused until the
window passes).

Errors: :class:`AccountsError` (a bad accounts file: line and reason).
"""

from __future__ import annotations

import hashlib
import hmac
import os
import re
import secrets
import time
from collections import OrderedDict, deque
from dataclasses import dataclass
from pathlib import Path

__all__ = ["ROLES", "Account", "AccountsError", "LoginThrottle", "Session", "SessionStore", "hash_password",
           "load_accounts", "set_account", "verify_password"]

ROLES = ("viewer", "operator")
_NAME = re.compile(r"^[A-Za-z0-9_.-]{1,64}$")
SCRYPT_N, SCRYPT_R, SCRYPT_P, SALT_BYTES, KEY_BYTES = 2**14, 8, 1, 16, 32


class AccountsError(ValueError):
    """The accounts file cannot be used (the message names the line and what is wrong)."""


@dataclass(frozen=True)
class Account:
    name: str
    role: str
    password_hash: str


def hash_password(password: str, *, n: int = SCRYPT_N, r: int = SCRYPT_R, p: int = SCRYPT_P) -> str:
    """``scrypt$N$r$p$salt_hex$key_hex`` for ``password`` with a fresh random salt."""
    salt = os.urandom(SALT_BYTES)
    key = hashlib.scrypt(password.encode(), salt=salt, n=n, r=r, p=p, dklen=KEY_BYTES, maxmem=64 * 2**20)
    return f"scrypt${n}${r}${p}${salt.hex()}${key.hex()}"


_DUMMY_HASH = None


def verify_password(password: str, stored: str | None) -> bool:
    """Whether ``password`` matches ``stored``; an unknown user (None) costs the same scrypt time."""
    global _DUMMY_HASH
    if stored is None:
        _DUMMY_HASH = _DUMMY_HASH or hash_password("not-a-password")
        stored, ok = _DUMMY_HASH, False
    else:
        ok = True
    try:
        scheme, n, r, p, salt_hex, key_hex = stored.split("$")
        if scheme != "scrypt":
            return False
        key = hashlib.scrypt(password.encode(), salt=bytes.fromhex(salt_hex), n=int(n), r=int(r), p=int(p),
                             dklen=len(key_hex) // 2, maxmem=64 * 2**20)
    except (ValueError, TypeError):
        return False
    return hmac.compare_digest(key.hex(), key_hex) and ok


def load_accounts(path: str | Path) -> dict[str, Account]:
    """The accounts in ``path``; :class:`AccountsError` for a missing file or a bad line."""
    try:
        text = Path(path).read_text()
    except OSError as err:
        raise AccountsError(f"cannot read accounts file {path}: {err.strerror or err}") from None
    out: dict[str, Account] = {}
    for i, line in enumerate(text.splitlines(), 1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        parts = line.split(":")
        if len(parts) != 3:
            raise AccountsError(f"{path}:{i}: want name:role:hash")
        name, role, h = parts
        if not _NAME.match(name):
            raise AccountsError(f"{path}:{i}: bad account name {name!r}")
        if role not in ROLES:
            raise AccountsError(f"{path}:{i}: role {role!r} is not one of {', '.join(ROLES)}")
        if not h.startswith("scrypt$") or h.count("$") != 5:
            raise AccountsError(f"{path}:{i}: the hash is not an scrypt hash (use `uavfuse console passwd`)")
        if name in out:
            raise AccountsError(f"{path}:{i}: account {name!r} appears twice")
        out[name] = Account(name, role, h)
    return out


def set_account(path: str | Path, name: str, role: str, password: str) -> None:
    """Add or replace one account in ``path`` (created with mode 0600 if missing)."""
    if not _NAME.match(name):
        raise AccountsError(f"bad account name {name!r}: letters, digits, '.', '_' or '-' (max 64)")
    if role not in ROLES:
        raise AccountsError(f"role {role!r} is not one of {', '.join(ROLES)}")
    if len(password) < 8:
        raise AccountsError("passwords need at least 8 characters")
    p = Path(path)
    accounts = load_accounts(p) if p.exists() else {}
    accounts[name] = Account(name, role, hash_password(password))
    body = "# uavfuse console accounts: name:role:scrypt hash (uavfuse console passwd)\n" + "".join(
        f"{a.name}:{a.role}:{a.password_hash}\n" for a in accounts.values())
    fd = os.open(p, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w") as f:
        f.write(body)


@dataclass
class Session:
    token: str
    user: str
    role: str
    csrf: str
    created_s: float
    last_seen_s: float

    @property
    def can_ack(self) -> bool:
        return self.role == "operator"


class SessionStore:
    """In-memory sessions with an absolute lifetime and an idle timeout (monotonic clock)."""

    def __init__(self, ttl_s: float = 8 * 3600, idle_s: float = 1800, max_sessions: int = 1000, clock=time.monotonic):
        self.ttl_s, self.idle_s, self.max_sessions = ttl_s, idle_s, max_sessions
        self._clock = clock
        self._s: OrderedDict[str, Session] = OrderedDict()

    def create(self, user: str, role: str) -> Session:
        now = self._clock()
        s = Session(secrets.token_urlsafe(32), user, role, secrets.token_urlsafe(32), now, now)
        self._s[s.token] = s
        while len(self._s) > self.max_sessions:
            self._s.popitem(last=False)
        return s

    def get(self, token: str | None) -> Session | None:
        """The live session for ``token`` (touching it), or None if unknown or expired."""
        if not token:
            return None
        s = self._s.get(token)
        if s is None:
            return None
        now = self._clock()
        if now - s.created_s > self.ttl_s or now - s.last_seen_s > self.idle_s:
            del self._s[token]
            return None
        s.last_seen_s = now
        return s

    def drop(self, token: str | None) -> None:
        self._s.pop(token or "", None)

    def __len__(self) -> int:
        return len(self._s)


class LoginThrottle:
    """At most ``max_failures`` failed logins per client address in ``window_s`` seconds."""

    def __init__(self, max_failures: int = 5, window_s: float = 60.0, clock=time.monotonic):
        self.max_failures, self.window_s, self._clock = max_failures, window_s, clock
        self._fails: dict[str, deque] = {}

    def blocked(self, addr: str) -> bool:
        q = self._fails.get(addr)
        if not q:
            return False
        now = self._clock()
        while q and now - q[0] > self.window_s:
            q.popleft()
        return len(q) >= self.max_failures

    def failed(self, addr: str) -> None:
        if len(self._fails) > 10000:
            self._fails.clear()
        self._fails.setdefault(addr, deque(maxlen=self.max_failures)).append(self._clock())
