"""No future information reaches the model's inputs or its normalisation."""
import numpy as np

from data_prep import normalize
from data_prep.prepare import prepare


def _perturb_after(tracks, t0, seed=0):
    """Raw tracks with every position after t0 moved at random."""
    out = tracks.copy()
    sel = out["t"] > t0 + 1e-9
    rng = np.random.default_rng(seed)
    out.loc[sel, "x"] += rng.normal(0, 3.0, sel.sum())
    out.loc[sel, "y"] += rng.normal(0, 3.0, sel.sum())
    return out, int(sel.sum())


def _keyed(arrays, meta):
    return {(meta["scenes"][s], int(a), float(t)): i
            for i, (s, a, t) in enumerate(zip(arrays["scene"], arrays["agent_id"], arrays["t_last"]))}


def test_changing_future_positions_leaves_the_inputs_unchanged(smoke_cfg, smoke_tracks):
    tracks, kinds = smoke_tracks
    t0 = 6.0
    moved, n = _perturb_after(tracks, t0)
    assert n > 100
    a = prepare(tracks, smoke_cfg.data, "s", kinds)
    b = prepare(moved, smoke_cfg.data, "s", kinds)
    checked = 0
    for split in ("train", "val", "test"):
        (xa, ma), (xb, mb) = a[split], b[split]
        ka, kb = _keyed(xa, ma), _keyed(xb, mb)
        for key, i in ka.items():
            if key[2] > t0 + 1e-9:
                continue  # the present lies after t0: its inputs may (and should) change
            j = kb[key]
            for name in ("obs_xy", "obs_mask", "ctx"):
                np.testing.assert_array_equal(xa[name][i], xb[name][j], err_msg=f"{name} of {key}")
            checked += 1
    assert checked > 50
    # the futures themselves did change (the test would be vacuous otherwise)
    xa, ma = a["train"]
    xb, mb = b["train"]
    kb = _keyed(xb, mb)
    changed = [not np.array_equal(xa["fut_xy"][i], xb["fut_xy"][kb[k]]) for k, i in _keyed(xa, ma).items()
               if k[2] <= t0 and k[2] + smoke_cfg.data.t_pred / smoke_cfg.data.rate_hz > t0 + 0.5]
    assert any(changed)


def test_normalisation_sees_the_training_split_only(smoke_cfg, smoke_tracks):
    """Move every position that no training window uses (held-out scenes, or the held-out time blocks
    when the split is in time, as in the smoke data): the statistics must not change."""
    tracks, kinds = smoke_tracks
    cfg = smoke_cfg.data
    a = prepare(tracks, cfg, "s", kinds)
    tr, meta = a["train"]
    last_used = {}  # scene -> last time any training window reads (its final future step)
    for s, t in zip(tr["scene"], tr["t_last"]):
        name = meta["scenes"][s]
        last_used[name] = max(last_used.get(name, -np.inf), t + cfg.t_pred / cfg.rate_hz)
    moved = tracks.copy()
    unused = moved["t"] > moved["scene"].map(last_used).fillna(-np.inf) + 1e-9
    assert unused.sum() > 100
    rng = np.random.default_rng(0)
    moved.loc[unused, "x"] += rng.normal(0, 3.0, unused.sum())
    moved.loc[unused, "y"] += rng.normal(0, 3.0, unused.sum())
    b = prepare(moved, cfg, "s", kinds)
    na = normalize.fit(tr, smoke_cfg.model.residual_cv)
    nb = normalize.fit(b["train"][0], smoke_cfg.model.residual_cv)
    for k in na:
        np.testing.assert_array_equal(na[k], nb[k], err_msg=k)
    assert not np.array_equal(a["test"][0]["obs_xy"], b["test"][0]["obs_xy"])
