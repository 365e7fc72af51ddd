"""Shared fixtures: the shrunk smoke config and its prepared data (simulated; seconds to build)."""
from __future__ import annotations

from pathlib import Path

import pytest

from ctxjax import config as config_lib

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="session")
def smoke_cfg():
    return config_lib.load(ROOT / "configs" / "smoke.py")


@pytest.fixture(scope="session")
def smoke_tracks(smoke_cfg):
    from data_prep.simulate import simulate

    return simulate(smoke_cfg.sim)


@pytest.fixture(scope="session")
def smoke_splits(smoke_cfg, smoke_tracks):
    from data_prep.prepare import prepare

    tracks, kinds = smoke_tracks
    return prepare(tracks, smoke_cfg.data, "simulated", kinds)
