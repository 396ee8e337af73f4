"""The radar classifier's data splits: disjoint seeds, and a part that is not in a split is refused."""

import pytest

from services.radar_training.splits import SPLITS, TRACKS_SEED, make_split


def test_every_split_has_seeds_of_its_own():
    seeds = [s for seeds, _n, _r in SPLITS.values() for s in seeds]
    assert len(seeds) == len(set(seeds)) and TRACKS_SEED not in seeds
    assert set(SPLITS) == {"train", "calibration", "grid", "held_out_radar"}


def test_a_seed_or_name_outside_the_splits_is_refused():
    with pytest.raises(ValueError, match="not a part"):
        make_split("grid", n=1, seed=SPLITS["train"][0][0])
    with pytest.raises(KeyError, match="unknown split"):
        make_split("test", n=1)
