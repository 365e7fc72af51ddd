"""Augmentation: a rotation/reflection of a window equals computing everything on rotated tracks."""
import jax
import numpy as np

from ctxjax.augment import rotate_reflect
from export.robot import features


def _grid():
    rng = np.random.default_rng(0)
    xy = np.cumsum(rng.normal(size=(6, 5, 2)) * 0.3, axis=0) + rng.uniform(0, 4, size=(1, 5, 2))
    mask = np.ones((6, 5), bool)
    mask[:2, 4] = False  # a short history: padded entries must stay zero
    return xy, mask


def test_rotation_is_equivariant_with_the_feature_pipeline():
    xy, mask = _grid()
    clus = dict(eps=1.0, min_samples=2, vel_weight_s=1.0)
    feats = features.grid_features(xy, mask, 0.4, **clus)
    # windows: observed = frames 0..3, future = 4..5, one per agent
    batch = {
        "obs_xy": np.where(mask[:4, :, None], xy[:4], 0).transpose(1, 0, 2).astype(np.float32),
        "fut_xy": xy[4:].transpose(1, 0, 2).astype(np.float32),
        "ctx": feats[:4].transpose(1, 0, 2),
    }
    out = jax.tree.map(np.asarray, rotate_reflect(batch, jax.random.PRNGKey(3), reflect=True))
    # per window one orthogonal map M (found by least squares from its positions); the window's
    # features must equal those computed from the raw tracks transformed by M
    for a in range(5):
        src = np.concatenate([batch["obs_xy"][a][mask[:4, a]], batch["fut_xy"][a]])
        dst = np.concatenate([out["obs_xy"][a][mask[:4, a]], out["fut_xy"][a]])
        m, *_ = np.linalg.lstsq(src, dst, rcond=None)  # dst = src @ m (linear, origin-fixed)
        np.testing.assert_allclose(m.T @ m, np.eye(2), atol=1e-4)
        # the window's transform applied to the whole scene: its dx, dy, heading move, the cluster
        # indices (distances) do not
        f_t = features.grid_features(xy @ m, mask, 0.4, **clus)
        np.testing.assert_allclose(out["ctx"][a], f_t[:4, a], atol=1e-4)
    # padded steps stay zero
    assert np.all(out["obs_xy"][4, :2] == 0) and np.all(out["ctx"][4, :2] == 0)


def test_rotation_depends_only_on_the_key():
    xy, mask = _grid()
    batch = {"obs_xy": xy[:4].transpose(1, 0, 2), "fut_xy": xy[4:].transpose(1, 0, 2),
             "ctx": np.zeros((5, 4, 10), np.float32)}
    a = rotate_reflect(batch, jax.random.PRNGKey(1))
    b = rotate_reflect(batch, jax.random.PRNGKey(1))
    c = rotate_reflect(batch, jax.random.PRNGKey(2))
    np.testing.assert_array_equal(a["obs_xy"], b["obs_xy"])
    assert not np.allclose(a["obs_xy"], c["obs_xy"])
