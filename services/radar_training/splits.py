"""The data splits of the radar classifier, each a seed of its own: train, calibration, held-out grid.

The rule (never broken by the recipe in :mod:`services.radar_training.train` or the
benchmark ``tests/benchmarks/radar_robustness.py``):

* ``train`` (seeds 1, 11, 21, 31, 41 and 51, simulated as parts in parallel) is the only
  split the optimiser sees;
* ``calibration`` (seed 4) fits the SNR-dependent temperature and nothing else;
* ``grid`` (seed 2) and ``held_out_radar`` (seed 3, a radar configuration no other split
  draws: :func:`services.radar_training.radars.held_out_radar`) are only reported on;
  no threshold, feature or hyper-parameter is chosen on them; nor on the tracks of
  ``tests/benchmarks/radar_tracks.py`` (:data:`TRACKS_SEED`).

All four draw the same mix: half the dwells on the two sites' radars, half on random radars
(except ``held_out_radar``), motion states, clutter scenes, second targets in the same or
adjacent range bins and rooftop multipath (:mod:`services.radar_training.dataset`).

    python -m services.radar_training.splits NAME [--seed S] [--n N] --out FILE.pkl
"""

from __future__ import annotations

import argparse
import pickle
from pathlib import Path

from common.config import load_site

__all__ = ["SPLITS", "TRACKS_SEED", "make_split"]

SITES = Path(__file__).resolve().parents[2] / "deploy" / "sites"
# name -> (seeds (one part each), default number of dwells per part, share on random radars)
SPLITS = {"train": ((1, 11, 21, 31, 41, 51, 61, 71, 81, 91, 101, 111), 1800, 0.5), "calibration": ((4,), 2400, 0.5),
          "grid": ((2,), 1500, 0.5), "held_out_radar": ((3,), 300, 0.0)}
TRACKS_SEED = 5  # the held-out tracks over dwells (tests/benchmarks/radar_tracks.py)


def make_split(name: str, n: int | None = None, seed: int | None = None) -> list:
    """The samples of one part of split ``name`` (:data:`SPLITS`): the part of ``seed`` (default:
    the split's first), ``n`` dwells (default: the split's own)."""
    from services.radar_training.dataset import make_dataset
    from services.radar_training.radars import held_out_radar

    if name not in SPLITS:
        raise KeyError(f"unknown split {name!r}; one of {sorted(SPLITS)}")
    seeds, n_default, random_radars = SPLITS[name]
    seed = seeds[0] if seed is None else seed
    if seed not in seeds:
        raise ValueError(f"seed {seed} is not a part of split {name!r} (its seeds: {seeds})")
    sp, sd = load_site(SITES / "paper.toml"), load_site(SITES / "demo.toml")
    if name == "held_out_radar":
        radars = [(sd, held_out_radar(sd.radar("west-radar")))]
    else:
        radars = [(sp, sp.radar("rad0")), (sd, sd.radar("west-radar"))]
    return make_dataset(radars, n or n_default, seed, random_radars=random_radars)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("name", choices=sorted(SPLITS))
    ap.add_argument("--n", type=int, default=None)
    ap.add_argument("--seed", type=int, default=None, help="which part (default: the split's first seed)")
    ap.add_argument("--out", required=True)
    args = ap.parse_args()
    Path(args.out).write_bytes(pickle.dumps(make_split(args.name, args.n, args.seed)))


if __name__ == "__main__":
    main()
