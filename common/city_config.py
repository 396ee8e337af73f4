"""City configuration: cells, districts and fusion shards over one site file.

A city file (``deploy/sites/city-*.toml``) names the site file that holds the rooftops,
sensors, fusion settings and bus (so ``uavfuse alerts --site`` and the console take that
site file unchanged), and adds:

* ``[cells]``: a grid of square cells over the site ENU plane (``origin_enu_m`` is the
  south-west corner, metres; ``size_m`` the side; cell ids ``c<col>-<row>``);
* ``[[districts]]``: each a set of cells and the endpoint of its district router; a rooftop
  belongs to the district whose cell holds it and connects to that router;
* ``[[shards]]``: the fusion shards that may run (each in a district); which shard owns
  which cell is decided at run time over the live ones (:mod:`services.city.ownership`);
* ``[city]``: name (= the site's name, the keys' site chunk), the core router endpoint,
  the overlap margin, the state rate and the handover gate.

Strict pydantic models as in :mod:`common.config`; :func:`load_city` raises
:class:`common.config.ConfigError` with every problem at its field path (problems of the
site file come prefixed ``city.site:``).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Annotated

from pydantic import Field, ValidationError

from common.config import ConfigError, SiteConfig, load_site, load_toml
from common.config_checks import StrictBase, pydantic_problems
from common.sensors import rooftop_enu_m

__all__ = ["City", "CityConfig", "cell_id", "load_city", "validate_city"]

Ident = Annotated[str, Field(pattern=r"^[A-Za-z0-9_-]{1,32}$")]
Vec2 = Annotated[list[float], Field(min_length=2, max_length=2)]
ENDPOINT_PROTOCOLS = ("tcp", "tls", "udp", "quic", "unixsock-stream")


def cell_id(col: int, row: int) -> str:
    """The id of the cell at column ``col`` (east) and row ``row`` (north)."""
    return f"c{col}-{row}"


class CityInfo(StrictBase):
    name: Ident = Field(description="the city's name: also the site name in every key")
    site: str = Field(description="the site file (rooftops, sensors, fusion, bus), relative to this file")
    core_router: str = Field(description="endpoint of the core router the district routers peer with")
    margin_m: float = Field(150.0, ge=0, le=5000, description="overlap margin around a shard's cells, metres")
    state_rate_hz: float = Field(5.0, gt=0, le=50, description="shard track-state publications per second")
    handover_gate_chi2: float = Field(16.3, gt=0, le=1000, description="same-object gate (chi-square, 3 dof)")
    handover_floor_m: float = Field(5.0, ge=0, le=1000, description="1-sigma added to each shard's position "
                                    "covariance in that gate, metres (two filters fed by different sensor subsets "
                                    "disagree by more than their covariances say)")
    peer_state_max_age_s: float = Field(1.0, gt=0, le=30, description="a peer's state older than this is ignored")
    camera_range_m: float = Field(300.0, gt=0, le=20_000, description="a camera detects small UAVs up to this range "
                                  "(metres): which cameras a shard subscribes to")


class CellGrid(StrictBase):
    origin_enu_m: Vec2 = Field(description="south-west corner of the grid, site ENU metres")
    size_m: float = Field(gt=10, le=100_000, description="side of one square cell, metres")
    cols: int = Field(ge=1, le=256)
    rows: int = Field(ge=1, le=256)

    def ids(self) -> list[str]:
        return [cell_id(c, r) for r in range(self.rows) for c in range(self.cols)]


class District(StrictBase):
    id: Ident
    router: str = Field(description="endpoint of this district's router (rooftops and shards connect here)")
    cells: list[str] = Field(min_length=1, description="cell ids of the district")


class ShardConfig(StrictBase):
    id: Ident
    district: Ident


class CityConfig(StrictBase):
    city: CityInfo
    cells: CellGrid
    districts: list[District] = Field(min_length=1, max_length=256)
    shards: list[ShardConfig] = Field(min_length=1, max_length=64)


@dataclass(frozen=True)
class City:
    """A validated city file with its site loaded.

    Attributes
    ----------
    config : the city file; site : the site file it names; site_path : that file's path.
    district_of_cell : {cell id: district id}; district_of_rooftop : {rooftop id: district id}.
    ordinal : {shard id: 1-based position in ``[[shards]]``} (each shard's id space).
    """

    config: CityConfig
    site: SiteConfig
    site_path: Path
    district_of_cell: dict[str, str]
    district_of_rooftop: dict[str, str]
    ordinal: dict[str, int]

    @property
    def name(self) -> str:
        return self.config.city.name

    def district(self, district_id: str) -> District:
        return next(d for d in self.config.districts if d.id == district_id)

    def shard(self, shard_id: str) -> ShardConfig:
        for s in self.config.shards:
            if s.id == shard_id:
                return s
        raise KeyError(f"no shard {shard_id!r} in city {self.name!r}")


def _endpoint_problem(ep: str) -> str | None:
    proto = ep.split("/", 1)[0]
    if "/" not in ep or proto not in ENDPOINT_PROTOCOLS:
        return f"endpoint {ep!r}: expected <protocol>/<host>:<port> with protocol one of {ENDPOINT_PROTOCOLS}"
    return None


def _reference_problems(cfg: CityConfig) -> list[tuple[str, str]]:
    out: list[tuple[str, str]] = []
    known = set(cfg.cells.ids())
    if (p := _endpoint_problem(cfg.city.core_router)) is not None:
        out.append(("city.core_router", p))
    seen_d: dict[str, int] = {}
    cell_at: dict[str, str] = {}
    for i, d in enumerate(cfg.districts):
        if d.id in seen_d:
            out.append((f"districts.{i}.id", f"duplicate district id {d.id!r} (also districts.{seen_d[d.id]})"))
        seen_d.setdefault(d.id, i)
        if (p := _endpoint_problem(d.router)) is not None:
            out.append((f"districts.{i}.router", p))
        for j, c in enumerate(d.cells):
            if c not in known:
                grid = f"c0-0 .. c{cfg.cells.cols - 1}-{cfg.cells.rows - 1}"
                out.append((f"districts.{i}.cells.{j}", f"unknown cell {c!r} (the grid has {grid})"))
            elif c in cell_at:
                out.append((f"districts.{i}.cells.{j}", f"cell {c!r} is already in district {cell_at[c]!r}"))
            else:
                cell_at[c] = d.id
    missing = [c for c in cfg.cells.ids() if c not in cell_at]
    if missing:
        out.append(("districts", f"cells in no district: {', '.join(missing)}"))
    seen_s: dict[str, int] = {}
    for i, s in enumerate(cfg.shards):
        if s.id in seen_s:
            out.append((f"shards.{i}.id", f"duplicate shard id {s.id!r} (also shards.{seen_s[s.id]})"))
        seen_s.setdefault(s.id, i)
        if s.district not in seen_d:
            out.append((f"shards.{i}.district", f"unknown district {s.district!r}"))
    return out


def _cell_of_xy(grid: CellGrid, x_m: float, y_m: float) -> str | None:
    col = int((x_m - grid.origin_enu_m[0]) // grid.size_m)
    row = int((y_m - grid.origin_enu_m[1]) // grid.size_m)
    return cell_id(col, row) if 0 <= col < grid.cols and 0 <= row < grid.rows else None


def validate_city(data: dict, source: str, base_dir: Path) -> City:
    """A parsed city TOML mapping (site path relative to ``base_dir``) as a :class:`City`."""
    try:
        cfg = CityConfig.model_validate(data)
    except ValidationError as err:
        raise ConfigError(source, pydantic_problems(err)) from None
    problems = _reference_problems(cfg)
    site_path = Path(cfg.city.site)
    site_path = site_path if site_path.is_absolute() else base_dir / site_path
    try:
        site = load_site(site_path)
    except ConfigError as err:
        problems += [("city.site", f"{err.source}: {path}: {why}") for path, why in err.problems]
        raise ConfigError(source, problems) from None
    if site.site.name != cfg.city.name:
        why = f"{cfg.city.name!r} differs from the site's name {site.site.name!r} (the keys' site chunk must be one)"
        problems.append(("city.name", why))
    district_of_cell = {c: d.id for d in cfg.districts for c in d.cells}
    district_of_rooftop = {}
    for i, r in enumerate(site.rooftops):
        x, y, _ = rooftop_enu_m(site, r.id)
        c = _cell_of_xy(cfg.cells, float(x), float(y))
        if c is None:
            problems.append(("city.site", f"rooftops.{i} ({r.id}) at [{x:.0f}, {y:.0f}] m lies outside the cell grid"))
        elif c in district_of_cell:
            district_of_rooftop[r.id] = district_of_cell[c]
    if problems:
        raise ConfigError(source, problems)
    return City(cfg, site, site_path, district_of_cell, district_of_rooftop,
                {s.id: i + 1 for i, s in enumerate(cfg.shards)})


def load_city(path: str | Path) -> City:
    """Read and validate a city TOML file and the site it names; :class:`ConfigError` on any problem."""
    p = Path(path)
    return validate_city(load_toml(p), str(p), p.resolve().parent)
