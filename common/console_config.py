"""The site file's ``[console]`` section: what ``uavfuse console`` draws beyond the site plan.

``tile_url`` (optional): a slippy-map tile server (``{z}/{x}/{y}`` Web Mercator tiles, e.g. an
OpenStreetMap-style server or one on the site's own network) drawn under the plan. The
console fetches the tiles itself (``/tiles/z/x/y`` on the console: the browsers need no
network beyond the console and the page's content security policy stays same-origin), so a
site without network simply shows the plan in metres: the map never needs the tiles.
"""

from __future__ import annotations

from typing import Annotated

from pydantic import Field

from common.config_checks import StrictBase

__all__ = ["ConsoleSettings"]


class ConsoleSettings(StrictBase):
    """``[console]``: optional map tiles."""

    tile_url: Annotated[str, Field(pattern=r"^https?://[^\s]*\{z\}[^\s]*\{x\}[^\s]*\{y\}[^\s]*$")] | None = Field(
        None, description="tile URL template with {z}, {x} and {y} (None: the plan alone)")
    tile_attribution: Annotated[str, Field(max_length=200)] = Field("", description="shown in the map's corner")
    tile_max_zoom: int = Field(19, ge=0, le=22, description="the tile server's highest zoom level")
