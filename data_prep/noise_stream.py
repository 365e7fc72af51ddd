"""Ground-truth trajectories -> what a people tracker publishes: a noisy, gappy, id-switching stream.

For testing and benchmarking the online predictor (export/robot/online.py) against a stream with known
truth. ``tracker_stream(tracks, rate_hz=15.0, jitter_sigma_m=0.05, dropout_p=0.1,
id_switch_rate_hz=0.0, seed=0)``:

Input
    ``tracks``: a raw-track table of ONE scene (pandas DataFrame with columns t [s], id (int), x, y
    [m]; a ``scene`` column is allowed if it holds a single value; any row order), e.g. one scene of
    data_prep.simulate or data_prep.resample output. Each id is one person, walking continuously
    from its first to its last row: positions are linearly interpolated between its rows (also
    across gaps in them; split a track with a real gap into two ids first, as data_prep.resample
    does). A ValueError for missing columns, several scenes, non-finite values, non-integer ids, an
    id with two rows at one t, or a non-positive rate / negative sigma / p outside [0, 1) / negative
    switch rate.
Clock
    Messages at t = t0 + k / rate_hz (k = 0, 1, ...; computed as t0 + k / rate_hz, never by
    accumulation) from t0 = the earliest ground-truth t up to the latest one (within 1e-9 s). A
    person is in the scene at a tick if the tick lies in [its first t, its last t] (within 1e-9 s);
    every tick gets a message, possibly with no tracks.
Noise, per published position
    x and y each get independent white Gaussian jitter of std jitter_sigma_m (the true position is
    the interpolated ground truth at the tick).
Dropouts
    Each person in the scene is missing from each message independently with probability dropout_p
    (a missed detection; the tracker still publishes the message with the others).
Id switches
    Per person, switch times form a Poisson process of rate id_switch_rate_hz over its time in the
    scene (exponential intervals from its first t). From a switch time on (ticks >= it), the person
    is published under a fresh id: integers above the largest true id, handed out in order of
    (switch time, true id). A person starts under its true id. Fresh ids of switches that no
    published message shows (all ticks of that fragment dropped out, or two switches between two
    ticks) are still handed out but never published.
Output
    ``Stream(messages, id_map, truth)``:
    messages: list of (stamp, [(id, x, y), ...]) in time order, rows in order of true id, ids int,
    stamps and positions Python floats -- ready for ``Predictor.update(stamp, rows)``;
    id_map: {published id: true id} for exactly the ids that appear in the messages;
    truth: DataFrame, one row per person per tick in the scene, sorted by (t, true_id), columns
    t, true_id, id (the id it is published under at that tick), x, y (clean, interpolated ground
    truth), x_pub, y_pub (published, NaN where dropped out), published (bool).
Determinism
    One generator numpy.random.default_rng(seed), drawn in a fixed order (switch times per person in
    true-id order, then dropouts, then jitter, over all (tick, person) pairs in truth order): the same
    arguments give the same stream.
"""
from __future__ import annotations

import collections
import math

import numpy as np
import pandas as pd

EDGE_S = 1e-9  # a tick this close outside a person's span (or the clock's) counts as inside [s]

Stream = collections.namedtuple("Stream", ["messages", "id_map", "truth"])
Stream.__doc__ = """tracker_stream's result: messages [(stamp, [(id, x, y), ...])], id_map {published id: true id},
truth (one row per person per tick: t, true_id, id, x, y, x_pub, y_pub, published)."""


def _checked(tracks: pd.DataFrame) -> pd.DataFrame:
    missing = [c for c in ("t", "id", "x", "y") if c not in tracks.columns]
    if missing:
        raise ValueError(f"tracks: missing columns {missing}")
    if "scene" in tracks.columns and tracks["scene"].nunique() > 1:
        raise ValueError(f"tracks: one scene expected, got {tracks['scene'].nunique()}")
    if len(tracks) == 0:
        raise ValueError("tracks: empty")
    df = pd.DataFrame({c: pd.to_numeric(tracks[c], errors="coerce").to_numpy(np.float64) for c in ("t", "x", "y")})
    if not np.isfinite(df.to_numpy()).all():
        raise ValueError("tracks: non-finite t, x or y")
    ids = pd.to_numeric(tracks["id"], errors="coerce").to_numpy(np.float64)
    if not (np.isfinite(ids).all() and (ids == np.round(ids)).all()):
        raise ValueError("tracks: ids must be integers")
    df["id"] = ids.astype(np.int64)
    df = df.sort_values(["id", "t"], kind="stable").reset_index(drop=True)
    if df.duplicated(["id", "t"]).any():
        raise ValueError("tracks: an id has two rows at one t")
    return df


def tracker_stream(tracks: pd.DataFrame, rate_hz: float = 15.0, jitter_sigma_m: float = 0.05,
                   dropout_p: float = 0.1, id_switch_rate_hz: float = 0.0, seed: int = 0) -> Stream:
    """The messages a people tracker at rate_hz would publish for these ground-truth tracks (module docstring)."""
    if not (rate_hz > 0 and math.isfinite(rate_hz)):
        raise ValueError(f"rate_hz must be > 0, got {rate_hz!r}")
    if not jitter_sigma_m >= 0:
        raise ValueError(f"jitter_sigma_m must be >= 0, got {jitter_sigma_m!r}")
    if not 0 <= dropout_p < 1:
        raise ValueError(f"dropout_p must be in [0, 1), got {dropout_p!r}")
    if not id_switch_rate_hz >= 0:
        raise ValueError(f"id_switch_rate_hz must be >= 0, got {id_switch_rate_hz!r}")
    df = _checked(tracks)
    rng = np.random.default_rng(seed)
    t0, t_end = float(df["t"].min()), float(df["t"].max())
    stamps = t0 + np.arange(int(math.floor((t_end - t0) * rate_hz + EDGE_S * rate_hz)) + 1) / rate_hz
    people = sorted(df["id"].unique().tolist())
    next_id = int(max(people)) + 1

    # switch times per person (true-id order), then fresh ids in order of (switch time, true id)
    switches = {}
    for pid in people:
        t = df.loc[df["id"] == pid, "t"].to_numpy()
        times = []
        if id_switch_rate_hz > 0:
            s = t[0]
            while True:
                s += rng.exponential(1.0 / id_switch_rate_hz)
                if s > t[-1] + EDGE_S:
                    break
                times.append(s)
        switches[pid] = times
    fresh = {}
    order = sorted((when, person, j) for person in people for j, when in enumerate(switches[person]))
    for _, person, j in order:  # fresh ids in order of (switch time, true id)
        fresh[(person, j)] = next_id
        next_id += 1

    parts = []
    for pid in people:
        g = df[df["id"] == pid]
        t, x, y = g["t"].to_numpy(), g["x"].to_numpy(), g["y"].to_numpy()
        k = stamps[(stamps >= t[0] - EDGE_S) & (stamps <= t[-1] + EDGE_S)]
        n_sw = np.searchsorted(np.asarray(switches[pid], np.float64), k, side="right")  # switches at or before
        pub = np.array([pid if j == 0 else fresh[(pid, j - 1)] for j in n_sw.tolist()], np.int64)
        tc = np.clip(k, t[0], t[-1])
        parts.append(pd.DataFrame({"t": k, "true_id": np.int64(pid), "id": pub,
                                   "x": np.interp(tc, t, x), "y": np.interp(tc, t, y)}))
    truth = pd.concat(parts, ignore_index=True).sort_values(["t", "true_id"], kind="stable").reset_index(drop=True)
    n = len(truth)
    published = rng.uniform(size=n) >= dropout_p
    jitter = rng.normal(0.0, 1.0, size=(n, 2)) * jitter_sigma_m
    truth["x_pub"] = np.where(published, truth["x"].to_numpy() + jitter[:, 0], np.nan)
    truth["y_pub"] = np.where(published, truth["y"].to_numpy() + jitter[:, 1], np.nan)
    truth["published"] = published

    rows = collections.defaultdict(list)
    pubd = truth[published]
    for t, i, xp, yp in zip(pubd["t"].tolist(), pubd["id"].tolist(), pubd["x_pub"].tolist(), pubd["y_pub"].tolist()):
        rows[t].append((int(i), xp, yp))
    messages = [(float(s), rows.get(float(s), [])) for s in stamps.tolist()]
    id_map = dict(zip(pubd["id"].tolist(), pubd["true_id"].tolist()))
    return Stream(messages, {int(k): int(v) for k, v in id_map.items()}, truth)
