"""The console's optional map tiles (``[console] tile_url``) against a local tile server, in a real browser.

A tile server on loopback answers every ``/z/x/y.png`` with a solid magenta tile and counts the
requests; the console (real process, real router) fetches them for the page (``/tiles/z/x/y``),
which draws them under the plan. Then the tile server goes away: the console answers 502 for
tiles it has not got, the page keeps drawing the plan and counts the failures.
"""

from __future__ import annotations

import http.server
import os
import threading
import urllib.error
import urllib.request

import cv2
import numpy as np
import pytest

from tests.conftest import SITES, free_port, start_router, stop_process
from tests.integration.console_support import launch_browser, start_console, wait_for

pytestmark = pytest.mark.slow
TILE_PNG = cv2.imencode(".png", np.full((256, 256, 3), (255, 0, 255), np.uint8))[1].tobytes()  # BGR magenta


class TileServer:
    def __init__(self):
        self.port, self.paths = free_port(), []
        outer = self

        class Handler(http.server.BaseHTTPRequestHandler):
            def do_GET(self):
                outer.paths.append(self.path)
                self.send_response(200)
                self.send_header("Content-Type", "image/png")
                self.send_header("Content-Length", str(len(TILE_PNG)))
                self.end_headers()
                self.wfile.write(TILE_PNG)

            def log_message(self, *_a):
                pass

        self.server = http.server.ThreadingHTTPServer(("127.0.0.1", self.port), Handler)
        threading.Thread(target=self.server.serve_forever, daemon=True).start()

    def close(self):
        self.server.shutdown()
        self.server.server_close()


MAGENTA_SHARE = """() => {
  const c = document.getElementById('map'), d = c.getContext('2d').getImageData(0, 0, c.width, c.height).data;
  let m = 0;
  for (let i = 0; i < d.length; i += 4) if (d[i] > 100 && d[i + 1] < 70 && d[i + 2] > 100) m++;
  return m / (d.length / 4);
}"""


def test_tiles_are_drawn_under_the_plan_and_their_loss_leaves_the_plan(tmp_path):
    from playwright.sync_api import sync_playwright

    assert os.path.exists("/usr/bin/chromium"), "Debian's chromium is needed (make sysdeps installs it)"
    tiles = TileServer()
    site = tmp_path / "site.toml"
    site.write_text((SITES / "demo.toml").read_text() + f'\n[console]\ntile_url = "http://127.0.0.1:{tiles.port}'
                    '/{z}/{x}/{y}.png"\ntile_attribution = "test tiles"\n')
    port = free_port()
    router = start_router(port)
    console, base = start_console(site, f"tcp/127.0.0.1:{port}", tmp_path / "console.log", "--loopback-role", "viewer")
    try:
        with sync_playwright() as pw:
            browser = launch_browser(pw)
            page = browser.new_page(viewport={"width": 1200, "height": 700})
            page.goto(base + "/")
            page.wait_for_function("() => window.__uavfuse && window.__uavfuse.link.state === 'open'", timeout=15000)
            wait_for(lambda: page.evaluate("() => window.__uavfuse.tiles.drawnCount") >= 4, 10, "tiles on the map")
            z, tile_px = page.evaluate("""() => { const u = window.__uavfuse, z = u.tiles.zoom(u.view);
                return [z, 2 * Math.PI * 6378137 * Math.cos(u.plan.origin.lat_deg * Math.PI / 180) / 2 ** z * u.view.pxPerM]; }""")
            assert 128 <= tile_px <= 512, tile_px  # the zoom whose tiles are about 256 px on screen
            assert tiles.paths and all(p.startswith(f"/{z}/") for p in tiles.paths), (z, tiles.paths)
            assert page.evaluate(MAGENTA_SHARE) > 0.3  # the tiles are drawn, under the plan
            assert page.evaluate("() => window.__uavfuse.tiles.failed") == 0
            tiles.close()
            n = len(tiles.paths)
            page.evaluate("() => { const v = window.__uavfuse.view; v.centerE_m += 3000; v.version++; }")  # unseen tiles
            wait_for(lambda: page.evaluate("() => window.__uavfuse.tiles.failed") >= 1, 10, "tile failures counted")
            assert len(tiles.paths) == n and page.evaluate(MAGENTA_SHARE) < 0.01  # nothing drawn where none came
            assert page.evaluate("() => window.__uavfuse.plan.rooftops.length") == 3  # the plan is still there
            browser.close()
        with pytest.raises(urllib.error.HTTPError) as bad:
            urllib.request.urlopen(base + "/tiles/25/0/0", timeout=5)
        assert bad.value.code == 400
    finally:
        stop_process(console)
        stop_process(router)
