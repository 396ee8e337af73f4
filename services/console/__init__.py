"""``uavfuse console``: the operator console, a live web picture of the site (ASGI + WebSockets).

Modules: :mod:`.command` (entry point), :mod:`.app` (HTTP routes, WebSocket), :mod:`.auth`
(accounts, sessions, CSRF), :mod:`.headers` (security headers), :mod:`.bridge` (the Zenoh side,
handing samples to the asyncio loop), :mod:`.state` (what the browsers are shown),
:mod:`.hub` (WebSocket fan-out), :mod:`.site_plan` (the site as map layers in ENU metres).
"""
