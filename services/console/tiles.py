"""Map tiles for the page, fetched by the console from the site's ``[console] tile_url``.

:class:`TileProxy` answers ``get(z, x, y)`` with ``(image bytes, content type)`` or None:
out-of-range coordinates are refused (``ValueError``), a server that is down, slow
(``TIMEOUT_S``) or answers anything but an image is counted (``failures``, one rate-limited
log line per reason) and answered None, so the page shows the plan alone. The newest
``CACHE_TILES`` tiles are kept in memory; a failure is remembered for ``RETRY_S`` so a
dead server is not asked again for every frame. Blocking: the app calls it in a thread.
"""

from __future__ import annotations

import logging
import threading
import time
import urllib.error
import urllib.request
from collections import OrderedDict

from common.logs import RejectCounter

__all__ = ["CACHE_TILES", "RETRY_S", "TIMEOUT_S", "TileProxy"]

log = logging.getLogger("uavfuse.console.tiles")
CACHE_TILES = 512
TIMEOUT_S = 3.0
RETRY_S = 30.0
MAX_BYTES = 1 << 20


class TileProxy:
    """Tiles of one URL template (``{z}``, ``{x}``, ``{y}``), cached."""

    def __init__(self, url_template: str, max_zoom: int = 19, user_agent: str = "uavfuse-console"):
        self.template, self.max_zoom, self.user_agent = url_template, max_zoom, user_agent
        self._cache: OrderedDict[tuple[int, int, int], tuple[bytes, str]] = OrderedDict()
        self._failed: dict[tuple[int, int, int], float] = {}
        self._lock = threading.Lock()
        self.failures = RejectCounter(log)
        self.fetched = 0

    def get(self, z: int, x: int, y: int) -> tuple[bytes, str] | None:
        if not (0 <= z <= self.max_zoom and 0 <= x < 2 ** z and 0 <= y < 2 ** z):
            raise ValueError(f"no tile {z}/{x}/{y} (zoom 0..{self.max_zoom}, x and y below 2^zoom)")
        key = (z, x, y)
        with self._lock:
            if key in self._cache:
                self._cache.move_to_end(key)
                return self._cache[key]
            if time.monotonic() - self._failed.get(key, -1e9) < RETRY_S:
                return None
        tile = self._fetch(key)
        with self._lock:
            if tile is None:
                self._failed[key] = time.monotonic()
                if len(self._failed) > CACHE_TILES:
                    self._failed.pop(next(iter(self._failed)))
                return None
            self._cache[key] = tile
            while len(self._cache) > CACHE_TILES:
                self._cache.popitem(last=False)
        return tile

    def _fetch(self, key: tuple[int, int, int]) -> tuple[bytes, str] | None:
        z, x, y = key
        url = self.template.replace("{z}", str(z)).replace("{x}", str(x)).replace("{y}", str(y))
        req = urllib.request.Request(url, headers={"User-Agent": self.user_agent})
        try:
            with urllib.request.urlopen(req, timeout=TIMEOUT_S) as res:
                ctype = res.headers.get_content_type()
                data = res.read(MAX_BYTES + 1)
        except (urllib.error.URLError, OSError, ValueError) as err:
            self.failures.reject("unreachable", f"{type(err).__name__}: {err}", url)
            return None
        if not ctype.startswith("image/") or len(data) > MAX_BYTES:
            self.failures.reject("not_an_image", f"{ctype}, {len(data)} bytes", url)
            return None
        self.fetched += 1
        return data, ctype
