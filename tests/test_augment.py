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


def test_speed_scale_equals_the_features_of_the_scaled_scene():
    """Each window scaled about its present position: positions, (dx, dy, speed) equal those computed from the scene
    scaled by the same factor, the clustering indices those of the scaled scene clustered at a scaled radius."""
    from ctxjax.augment import speed_scale

    xy, mask = _grid()
    clus = dict(eps=1.0, min_samples=2, vel_weight_s=1.0)
    feats = features.grid_features(xy, mask, 0.4, **clus)
    obs_mask = mask[:4].T
    fut_mask = np.ones((5, 2), bool)
    fut_mask[1, 1] = False  # an unknown future step stays zero
    batch = {
        "obs_xy": np.where(obs_mask[..., None], xy[:4].transpose(1, 0, 2), 0).astype(np.float32),
        "obs_mask": obs_mask,
        "fut_xy": np.where(fut_mask[..., None], xy[4:].transpose(1, 0, 2), 0).astype(np.float32),
        "fut_mask": fut_mask,
        "ctx": feats[:4].transpose(1, 0, 2),
        "nbr": np.arange(5 * 3 * 4, dtype=np.float32).reshape(5, 3, 4),
        "scene_noise": features.scene_noise(xy, mask, np.full(5, 3), 4),  # the scene's jitter at the present frame
    }
    assert np.all(batch["scene_noise"][:, 1] > 0)
    out = jax.tree.map(np.asarray, speed_scale(batch, jax.random.PRNGKey(4), 2.0))
    present = batch["obs_xy"][:, -1]
    # the factor of each window, from one valid offset; all within [1/2, 2] and not all 1
    s = (out["obs_xy"][:, 0, 0] - present[:, 0]) / (batch["obs_xy"][:, 0, 0] - present[:, 0])
    s[4] = (out["obs_xy"][4, 2, 0] - present[4, 0]) / (batch["obs_xy"][4, 2, 0] - present[4, 0])
    assert np.all((s >= 0.5 - 1e-6) & (s <= 2.0 + 1e-6)) and np.ptp(s) > 0.1
    for a in range(5):
        scaled = present[a] + s[a] * (xy - present[a])  # the whole scene scaled about this window's present
        f_t = features.grid_features(scaled, mask, 0.4, eps=s[a] * 1.0, min_samples=2, vel_weight_s=1.0)
        np.testing.assert_allclose(out["ctx"][a], f_t[:4, a], rtol=1e-4, atol=1e-4)
        np.testing.assert_allclose(out["obs_xy"][a][obs_mask[a]], scaled[:4][obs_mask[a], a], atol=1e-4)
        np.testing.assert_allclose(out["fut_xy"][a][fut_mask[a]], scaled[4:][fut_mask[a], a], atol=1e-4)
        np.testing.assert_allclose(out["nbr"][a], s[a] * batch["nbr"][a], rtol=1e-5)
        np.testing.assert_allclose(out["scene_noise"][a], features.scene_noise(scaled, mask, [3], 4)[0], atol=1e-5)
    assert np.all(out["obs_xy"][4, :2] == 0) and np.all(out["ctx"][4, :2] == 0) and np.all(out["fut_xy"][1, 1] == 0)
