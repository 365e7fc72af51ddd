"""Perception noise (data_prep/noise.py), the constant-velocity Kalman filter (export.robot.runtime.cv_kalman) as
baseline and model front end, noise augmentation in preparation, and eval.robustness."""
import os
from pathlib import Path

import jax.numpy as jnp
import numpy as np
import pandas as pd
import pytest

from data_prep import normalize
from configs.schema import ConfigError, NoiseConfig, validate_section
from data_prep import noise
from data_prep import prepare as prep
from eval import baselines
from export.robot import runtime

ROOT = Path(__file__).resolve().parents[1]
SHARED = Path(os.environ.get("CTXJAX_SHARED_DATA", ROOT.parent / "shared" / "data"))


# ------------------------------------------------------------------------------------ Kalman filter


def test_kalman_hand_computed_three_steps():
    # z = 0, 1, 3 at steps 0..2; q = 0, r = 1. Two-point start at step 1: p = 1, v = 1, P = [[1, 1], [1, 2]].
    # Step 2: predict p = 2, v = 1, P = [[1+2+2, 1+2], [3, 2]] = [[5, 3], [3, 2]]; S = 6, K = (5/6, 3/6);
    # innovation 1 -> p = 2 + 5/6, v = 1 + 1/2.
    xy = np.array([[[0.0, 0.0], [1.0, 0.0], [3.0, 0.0]]])
    pos, vel = runtime.cv_kalman(xy, np.ones((1, 3), bool), 0.0, 1.0)
    np.testing.assert_allclose(pos, [[2 + 5 / 6, 0.0]], rtol=1e-12)
    np.testing.assert_allclose(vel, [[1.5, 0.0]], rtol=1e-12)


def test_kalman_holes_two_points_one_point_and_straight_lines():
    t = np.arange(8.0)
    line = np.stack([1.0 + 0.3 * t, 2.0 - 0.1 * t], -1)  # noiseless straight line
    xy = np.repeat(line[None], 4, axis=0)
    mask = np.ones((4, 8), bool)
    mask[1, [0, 2, 3, 5]] = False  # holes
    mask[2, :5] = False  # valid at 5, 6, 7
    mask[2, 6] = False  # two valid steps, 2 steps apart
    mask[3, :7] = False  # the present only
    xy = np.where(mask[..., None], xy, 0.0)
    pos, vel = runtime.cv_kalman(xy, mask, 1e-3, 0.05)
    np.testing.assert_allclose(pos[:3], np.repeat(line[-1:], 3, 0), atol=1e-12)  # exact on a line, holes or not
    np.testing.assert_allclose(vel[:3], [[0.3, -0.1]] * 3, atol=1e-12)
    np.testing.assert_allclose(pos[3], line[-1])
    np.testing.assert_allclose(vel[3], [0.0, 0.0])  # one valid step: standing


def test_kalman_jax_equals_numpy_with_holes():
    rng = np.random.default_rng(0)
    t = np.arange(8)
    xy = rng.uniform(0, 15, (300, 1, 2)) + rng.normal(0, 0.5, (300, 1, 2)) * t[None, :, None]
    xy += rng.normal(0, 0.1, xy.shape)
    mask = rng.random((300, 8)) > 0.4
    mask[:, -1] = True
    xy = np.where(mask[..., None], xy, 0.0)
    for q, r in ((1e-6, 0.003), (1e-3, 0.05), (1.0, 1.0)):
        p64, v64 = runtime.cv_kalman(xy, mask, q, r)
        p32, v32 = runtime.cv_kalman(jnp.asarray(xy, jnp.float32), jnp.asarray(mask), jnp.float32(q), jnp.float32(r),
                                     jnp)
        assert np.max(np.abs(np.asarray(p32) - p64)) < 1e-5
        assert np.max(np.abs(np.asarray(v32) - v64)) < 1e-5


def test_kalman_loglik_hand_computed_and_bank_of_one_is_the_filter():
    # the three-step case above: one update, innovation (1, 0), S = 6 on each axis -> -(1/6 + 2 log 6) / 2
    xy = np.array([[[0.0, 0.0], [1.0, 0.0], [3.0, 0.0]]])
    _, _, ll = runtime.cv_kalman(xy, np.ones((1, 3), bool), 0.0, 1.0, loglik=True)
    np.testing.assert_allclose(ll, [-0.5 * (1 / 6 + 2 * np.log(6.0))], rtol=1e-12)
    w = _noisy_walkers(50)
    pos, vel = runtime.cv_kalman(w["obs_xy"], w["obs_mask"], 1e-3, 0.1)
    bpos, bvel, post = runtime.kalman_bank(w["obs_xy"], w["obs_mask"], 1e-3, [0.1])
    np.testing.assert_allclose(bpos, pos, atol=1e-12)
    np.testing.assert_allclose(bvel, vel, atol=1e-12)
    np.testing.assert_allclose(post, 1.0)


def test_kalman_bank_weights_the_noise_level_it_sees():
    rs = runtime.KF_BANK_R
    clean = _noisy_walkers(400, sigma=0.0)
    _, _, post = runtime.kalman_bank(clean["obs_xy"] + 0.002 * np.sin(np.arange(8))[None, :, None],
                                     clean["obs_mask"], 1e-4, rs)
    np.testing.assert_allclose(post.sum(1), 1.0, rtol=1e-12)
    assert post[:, 0].mean() > 0.6  # mm wiggle on a line: the smallest r
    noisy = _noisy_walkers(400, sigma=0.2, seed=1)
    _, _, post = runtime.kalman_bank(noisy["obs_xy"], noisy["obs_mask"], 1e-4, rs)
    assert post[:, np.asarray(rs) >= 0.1].sum(1).mean() > 0.8  # 0.2 m jitter: the large ones
    short = np.zeros((3, 8), bool)
    short[:, -2:] = True  # two valid steps: no innovation, uniform posterior, the two-point state
    pos, vel, post = runtime.kalman_bank(np.where(short[..., None], noisy["obs_xy"][:3], 0.0), short, 1e-4, rs)
    np.testing.assert_allclose(post, 1.0 / len(rs), rtol=1e-12)
    np.testing.assert_allclose(vel, noisy["obs_xy"][:3, -1] - noisy["obs_xy"][:3, -2], atol=1e-12)


def test_filtered_track_ends_in_the_present_state_and_holds_at_holes():
    w = _noisy_walkers(40, sigma=0.1, seed=5)
    mask = w["obs_mask"].copy()
    mask[:, 3] = False
    xy = np.where(mask[..., None], w["obs_xy"], 0.0)
    pos, vel, ll, seq_pos, seq_vel = runtime.cv_kalman(xy, mask, 1e-3, 0.1, loglik=True, sequence=True)
    np.testing.assert_allclose(seq_pos[:, -1], pos, atol=0)
    np.testing.assert_allclose(seq_vel[:, -1], vel, atol=0)
    np.testing.assert_allclose(seq_pos[:, 0], xy[:, 0], atol=0)  # the first valid step is taken as measured
    np.testing.assert_allclose(seq_vel[:, 0], 0.0)
    np.testing.assert_allclose(seq_pos[:, 3], seq_pos[:, 2] + seq_vel[:, 2], atol=1e-12)  # a hole: predicted only
    np.testing.assert_allclose(seq_vel[:, 3], seq_vel[:, 2], atol=1e-12)
    bpos, bvel, post, bseq_pos, bseq_vel = runtime.kalman_bank(xy, mask, 1e-3, runtime.KF_BANK_R, sequence=True)
    np.testing.assert_allclose(bseq_pos[:, -1], bpos, atol=1e-12)
    np.testing.assert_allclose(bseq_vel[:, -1], bvel, atol=1e-12)


def test_kalman_bank_jax_equals_numpy_with_holes():
    rng = np.random.default_rng(3)
    t = np.arange(8)
    xy = rng.uniform(0, 15, (300, 1, 2)) + rng.normal(0, 0.5, (300, 1, 2)) * t[None, :, None]
    xy += rng.normal(0, 0.1, xy.shape) * rng.uniform(0, 2, (300, 1, 1))
    mask = rng.random((300, 8)) > 0.3
    mask[:, -1] = True
    xy = np.where(mask[..., None], xy, 0.0)
    p64, v64, w64 = runtime.kalman_bank(xy, mask, 1e-3, runtime.KF_BANK_R)
    p32, v32, w32 = runtime.kalman_bank(jnp.asarray(xy, jnp.float32), jnp.asarray(mask), jnp.float32(1e-3),
                                        jnp.asarray(runtime.KF_BANK_R, jnp.float32), jnp)
    assert np.max(np.abs(np.asarray(p32) - p64)) < 1e-5
    assert np.max(np.abs(np.asarray(v32) - v64)) < 1e-5
    # the posterior: exp of likelihood differences of up to ~1e3 in float32 -> a few 1e-5 (the states above
    # and the model's predictions, tests/test_model_options.py, stay within 1e-5)
    assert np.max(np.abs(np.asarray(w32) - w64)) < 1e-4


def test_adaptive_bank_fitted_tracks_clean_and_jittery_walkers():
    def ade(p, w):
        return float(np.mean(np.linalg.norm(p - w["fut_xy"], axis=-1)))

    for sigma in (0.0, 0.15):
        w = _noisy_walkers(sigma=sigma, seed=2)
        q = normalize.fit_kalman_bank(w["obs_xy"], w["obs_mask"], w["fut_xy"], w["fut_mask"])
        assert 1e-6 <= q <= 1.0
        pred = runtime.base_prediction(w["obs_xy"], w["obs_mask"], None, 12, True, "adaptive", q, runtime.KF_BANK_R)
        cv = ade(baselines.constant_velocity(w["obs_xy"], w["obs_mask"], 12), w)
        if sigma == 0:
            assert ade(pred, w) < 0.01  # straight lines: exact up to the mm hypothesis
        else:
            assert ade(pred, w) < 0.5 * cv  # jitter: smoothed


def test_still_filter_hand_computed_and_the_mean_of_its_steps():
    # z = 0, 1, 3 (x), q = 0, r = 1: p = 0 (var 1); then a = 1, s = 2, k = 1/2 -> p = 1/2 (var 1/2);
    # then a = 1/2, s = 3/2, k = 1/3, innovation 5/2 -> p = 1/2 + 5/6 = 4/3, the mean; ll of that third step only
    xy = np.array([[[0.0, 0.0], [1.0, 0.0], [3.0, 0.0]]])
    pos, ll = runtime.still_kalman(xy, np.ones((1, 3), bool), 0.0, 1.0)
    np.testing.assert_allclose(pos, [[4 / 3, 0.0]], rtol=1e-12)
    np.testing.assert_allclose(ll, [-0.5 * ((5 / 2) ** 2 / 1.5 + 2 * np.log(1.5))], rtol=1e-12)
    rng = np.random.default_rng(4)
    xy = rng.normal(0, 1, (20, 8, 2))
    mask = rng.random((20, 8)) > 0.3
    mask[:, -1] = True
    xy = np.where(mask[..., None], xy, 0.0)
    pos, _, seq = runtime.still_kalman(xy, mask, 0.0, 0.3, sequence=True)  # q = 0: the mean of the valid steps
    np.testing.assert_allclose(pos, (xy * mask[..., None]).sum(1) / mask.sum(1)[:, None], atol=1e-12)
    np.testing.assert_allclose(seq[:, -1], pos, atol=0)
    p32, ll32 = runtime.still_kalman(jnp.asarray(xy, jnp.float32), jnp.asarray(mask), jnp.float32(1e-3),
                                     jnp.float32(0.1), jnp)
    p64, ll64 = runtime.still_kalman(xy, mask, 1e-3, 0.1)
    assert np.max(np.abs(np.asarray(p32) - p64)) < 1e-5
    assert np.max(np.abs(np.asarray(ll32) - ll64) / np.maximum(1.0, np.abs(ll64))) < 1e-5


def test_still_bank_holds_a_standing_person_and_lets_walkers_walk():
    rs, sq = runtime.KF_BANK_R, runtime.KF_STILL_Q
    rng = np.random.default_rng(6)
    j = len(rs)
    standing = {"obs_xy": rng.uniform(0, 10, (400, 1, 2)) + rng.normal(0, 0.1, (400, 8, 2)),
                "obs_mask": np.ones((400, 8), bool)}
    pos, vel, post = runtime.kalman_bank(standing["obs_xy"], standing["obs_mask"], 1e-3, rs, still_q=sq)
    assert post.shape == (400, 2 * j)
    np.testing.assert_allclose(post.sum(1), 1.0, rtol=1e-12)
    assert post[:, j:].sum(1).mean() > 0.8  # 0.1 m jitter around one place: standing
    _, plain_vel, _ = runtime.kalman_bank(standing["obs_xy"], standing["obs_mask"], 1e-3, rs)
    speed = np.linalg.norm(vel, axis=-1).mean()
    assert speed < 0.5 * np.linalg.norm(plain_vel, axis=-1).mean()  # the jitter is not extrapolated
    walkers = _noisy_walkers(400, sigma=0.02, seed=7)
    moving = np.linalg.norm(walkers["obs_xy"][:, -1] - walkers["obs_xy"][:, 0], axis=-1) > 1.0
    pos, vel, post = runtime.kalman_bank(walkers["obs_xy"], walkers["obs_mask"], 1e-3, rs, still_q=sq)
    assert post[moving, j:].sum(1).max() < 1e-3  # walking over a metre in 3 s: not standing
    _, walk_vel, _ = runtime.kalman_bank(walkers["obs_xy"], walkers["obs_mask"], 1e-3, rs)
    assert np.abs(vel[moving] - walk_vel[moving]).max() < 1e-3  # the plain bank's state
    short = np.zeros((3, 8), bool)
    short[:, -2:] = True  # two valid steps: the standing hypotheses weigh 0, the plain bank's two-point state
    xy = np.where(short[..., None], walkers["obs_xy"][:3], 0.0)
    p, v, w = runtime.kalman_bank(xy, short, 1e-3, rs, still_q=sq)
    p0, v0, w0 = runtime.kalman_bank(xy, short, 1e-3, rs)
    np.testing.assert_allclose(w[:, j:], 0.0, atol=0)
    np.testing.assert_allclose(w[:, :j], w0, atol=1e-12)
    np.testing.assert_allclose(p, p0, atol=1e-12)
    np.testing.assert_allclose(v, v0, atol=1e-12)


def test_still_bank_jax_equals_numpy_with_holes_and_its_track():
    rng = np.random.default_rng(8)
    t = np.arange(8)
    walking = rng.random((300, 1, 1)) < 0.5
    xy = rng.uniform(0, 15, (300, 1, 2)) + walking * rng.normal(0, 0.5, (300, 1, 2)) * t[None, :, None]
    xy += rng.normal(0, 0.1, xy.shape) * rng.uniform(0, 2, (300, 1, 1))
    mask = rng.random((300, 8)) > 0.3
    mask[:, -1] = True
    xy = np.where(mask[..., None], xy, 0.0)
    out64 = runtime.kalman_bank(xy, mask, 1e-3, runtime.KF_BANK_R, sequence=True, still_q=runtime.KF_STILL_Q)
    out32 = runtime.kalman_bank(jnp.asarray(xy, jnp.float32), jnp.asarray(mask), jnp.float32(1e-3),
                                jnp.asarray(runtime.KF_BANK_R, jnp.float32), jnp, sequence=True,
                                still_q=jnp.float32(runtime.KF_STILL_Q))
    for k, (a64, a32) in enumerate(zip(out64, out32)):
        assert np.max(np.abs(np.asarray(a32) - a64)) < (1e-4 if k == 2 else 1e-5), k  # the posterior: see above
    np.testing.assert_allclose(out64[3][:, -1], out64[0], atol=1e-12)  # the track ends in the present state
    np.testing.assert_allclose(out64[4][:, -1], out64[1], atol=1e-12)


def _gls(z, mask, s, phi, r0, moving):
    """Batch least squares of one window under ar_kalman's model with q = 0: p_t = p_T + (t - T) v (moving) or
    p_t = p_T, z_t = p_t + n_t + e_t, Cov(n_i, n_j) = s^2 phi^|i - j|, e white r0^2. (p_T (2,), v (2,))."""
    t = np.flatnonzero(mask)
    design = np.stack([np.ones(len(t)), t - (len(mask) - 1.0)], 1) if moving else np.ones((len(t), 1))
    cov = s * s * phi ** np.abs(t[:, None] - t[None, :]) + r0 * r0 * np.eye(len(t))
    info = design.T @ np.linalg.solve(cov, design)
    est = np.linalg.solve(info, design.T @ np.linalg.solve(cov, z[t]))
    return est[0], (est[1] if moving else np.zeros(2))


@pytest.mark.parametrize("moving", [True, False], ids=["moving", "standing"])
def test_ar_filter_is_batch_least_squares_without_process_noise(moving):
    # with q = 0 the two-point (or one-point) start and the updates are the exact posterior of a flat prior on
    # the motion, so the filter must give the generalised least-squares fit of the whole window
    rng = np.random.default_rng(11)
    n, s, phi, r0 = 12, 0.15, 0.8, 0.03
    xy = rng.normal(0, 1, (n, 8, 2)) + np.arange(8)[None, :, None] * rng.normal(0, 0.5, (n, 1, 2))
    mask = rng.random((n, 8)) > 0.3
    mask[:, -1] = True
    mask[0] = True  # one full row; with holes elsewhere the masked path runs
    mask[1, :6] = False  # two valid steps: the two-point state
    for rows in (mask, np.ones_like(mask)):  # the masked path, then the all-valid fast path
        xz = np.where(rows[..., None], xy, 0.0)
        pos, vel, _ = runtime.ar_kalman(xz, rows, 0.0, np.tile([s, phi, r0], (n, 1)), moving)
        for i in range(n):
            if rows[i].sum() < (2 if moving else 1):
                continue
            p_want, v_want = _gls(xz[i], rows[i], s, phi, r0, moving)
            np.testing.assert_allclose(pos[i], p_want, atol=1e-9)
            np.testing.assert_allclose(vel[i], v_want, atol=1e-9)


def test_ar_filter_without_drift_is_the_white_filter_and_its_fast_path_is_bitwise():
    rng = np.random.default_rng(12)
    xy = rng.normal(0, 1, (30, 8, 2)) + np.arange(8)[None, :, None] * rng.normal(0, 0.5, (30, 1, 2))
    mask = rng.random((30, 8)) > 0.3
    mask[:, -1] = True
    xy = np.where(mask[..., None], xy, 0.0)
    white = np.tile([0.0, 0.0, 0.1], (30, 1))
    pos, vel, ll = runtime.ar_kalman(xy, mask, 1e-2, white, True)
    p0, v0, ll0 = runtime.cv_kalman(xy, mask, 1e-2, 0.1, loglik=True)
    np.testing.assert_allclose(pos, p0, atol=1e-12)
    np.testing.assert_allclose(vel, v0, atol=1e-12)
    np.testing.assert_allclose(ll, ll0, atol=1e-9)
    pos, vel, ll = runtime.ar_kalman(xy, mask, 1e-3, white, False)
    p0, ll0 = runtime.still_kalman(xy, mask, 1e-3, 0.1)
    np.testing.assert_allclose(pos, p0, atol=1e-12)
    np.testing.assert_allclose(ll, ll0, atol=1e-9)
    assert np.all(vel == 0.0)  # standing: the velocity stays exactly 0
    full = np.ones_like(mask)
    rows = np.tile([[0.1, 0.8, 0.01], [0.0, 0.0, 0.05]], (15, 1))
    moving = np.arange(30) % 3 > 0
    fast = runtime.ar_kalman(xy.astype(np.float32), full, np.float32(1e-2), rows.astype(np.float32), moving,
                             sequence=True)
    slow = runtime.ar_kalman(xy.astype(np.float32), full, np.float32(1e-2), rows.astype(np.float32), moving,
                             sequence=True, fast=False)
    for a, b in zip(fast, slow):
        assert a.dtype == np.float32 and np.array_equal(a, b)


def _drifting(n, sigma, tau_steps, rng, speed=0.0):
    """n people at random places, standing (speed 0) or walking, seen through AR(1) noise (data_prep/noise.py)."""
    phi = np.exp(-1.0 / tau_steps)
    e = rng.normal(0, sigma, (n, 2))
    drift = [e]
    for _ in range(7):
        e = phi * e + np.sqrt(1 - phi * phi) * sigma * rng.normal(0, 1, (n, 2))
        drift.append(e)
    heading = rng.uniform(0, 2 * np.pi, (n, 1))
    v = speed * np.concatenate([np.cos(heading), np.sin(heading)], 1)
    clean = rng.uniform(0, 10, (n, 1, 2)) + v[:, None, :] * np.arange(8)[None, :, None]
    return clean, clean + np.stack(drift, 1)


def test_ar_bank_holds_a_drifting_standing_person_and_lets_walkers_walk():
    rs, sq, ar = runtime.KF_BANK_R, runtime.KF_STILL_Q, runtime.ar_hypotheses(2.5)
    j, a = len(rs), len(ar)
    rng = np.random.default_rng(13)
    full = np.ones((600, 8), bool)
    clean, obs = _drifting(600, 0.15, 2.5, rng)  # 0.15 m drift over 1 s, standing
    pos, vel, post = runtime.kalman_bank(obs, full, 1e-3, rs, still_q=sq, ar=ar)
    assert post.shape == (600, 2 * j + 2 * a)
    np.testing.assert_allclose(post.sum(1), 1.0, rtol=1e-12)
    assert post[:, 2 * j + a:].sum(1).mean() > 0.5  # explained as standing with drift
    _, still_vel, _ = runtime.kalman_bank(obs, full, 1e-3, rs, still_q=sq)
    speed, still_speed = np.linalg.norm(vel, axis=-1).mean(), np.linalg.norm(still_vel, axis=-1).mean()
    assert speed < 0.7 * still_speed  # the drift is not extrapolated as slow walking
    clean, obs = _drifting(600, 0.02, 2.5, rng, speed=0.5)  # walking 0.5 m/step, small drift
    pos, vel, post = runtime.kalman_bank(obs, full, 1e-3, rs, still_q=sq, ar=ar)
    standing = post[:, j:2 * j].sum(1) + post[:, 2 * j + a:].sum(1)
    assert standing.max() < 1e-3
    walk = np.linalg.norm(vel, axis=-1)
    assert abs(walk.mean() - 0.5) < 0.01 and np.abs(walk - 0.5).max() < 0.1  # their speed, unbiased
    short = np.zeros((3, 8), bool)
    short[:, -2:] = True  # two valid steps: the standing hypotheses weigh 0, the two-point state
    xy = np.where(short[..., None], obs[:3], 0.0)
    p, v, w = runtime.kalman_bank(xy, short, 1e-3, rs, still_q=sq, ar=ar)
    p0, v0, _ = runtime.kalman_bank(xy, short, 1e-3, rs)
    np.testing.assert_allclose(w[:, j:2 * j], 0.0, atol=0)
    np.testing.assert_allclose(w[:, 2 * j + a:], 0.0, atol=0)
    np.testing.assert_allclose(p, p0, atol=1e-12)
    np.testing.assert_allclose(v, v0, atol=1e-12)


def test_ar_bank_jax_equals_numpy_with_holes_and_its_track():
    rng = np.random.default_rng(14)
    clean, xy = _drifting(300, 0.1, 2.5, rng, speed=0.3)
    xy[::2] = clean[::2, -1:, :] + (xy[::2] - clean[::2])  # half of them standing
    mask = rng.random((300, 8)) > 0.3
    mask[:, -1] = True
    xy = np.where(mask[..., None], xy, 0.0)
    ar = runtime.ar_hypotheses(2.5)
    out64 = runtime.kalman_bank(xy, mask, 1e-3, runtime.KF_BANK_R, sequence=True, still_q=runtime.KF_STILL_Q, ar=ar)
    out32 = runtime.kalman_bank(jnp.asarray(xy, jnp.float32), jnp.asarray(mask), jnp.float32(1e-3),
                                jnp.asarray(runtime.KF_BANK_R, jnp.float32), jnp, sequence=True,
                                still_q=jnp.float32(runtime.KF_STILL_Q), ar=jnp.asarray(ar))
    for k, (a64, a32) in enumerate(zip(out64, out32)):
        assert np.max(np.abs(np.asarray(a32) - a64)) < (1e-4 if k == 2 else 1e-5), k  # the posterior: see above
    np.testing.assert_allclose(out64[3][:, -1], out64[0], atol=1e-12)  # the track ends in the present state
    np.testing.assert_allclose(out64[4][:, -1], out64[1], atol=1e-12)
    np.testing.assert_allclose(runtime.ar_hypotheses(2.5)[:, 1], np.exp(-1.0 / (2.5 * runtime.KF_AR_TAU_S)), rtol=1e-6)


def test_slow_bank_gives_straight_walkers_the_low_process_noise():
    # 0.2 m white noise on people who walk dead straight: the low-q hypotheses explain the innovations better,
    # so they take the weight, and the velocity is closer to the true one than with the fitted q alone
    rs, sq, ar = runtime.KF_BANK_R, runtime.KF_STILL_Q, runtime.ar_hypotheses(2.5)
    j, a = len(rs), len(ar)
    rng = np.random.default_rng(15)
    clean, _ = _drifting(800, 0.0, 2.5, rng, speed=0.5)
    obs = clean + rng.normal(0, 0.2, clean.shape)
    full = np.ones((800, 8), bool)
    q = 3e-3
    qs = q * np.asarray(runtime.KF_Q_FACTORS)
    _, vel, post = runtime.kalman_bank(obs, full, qs, rs, still_q=sq, ar=ar)
    assert post.shape == (800, (len(qs) + 1) * (j + a))
    np.testing.assert_allclose(post.sum(1), 1.0, rtol=1e-12)
    low = post[:, j:2 * j].sum(1) + post[:, 3 * j + a:3 * j + 2 * a].sum(1)  # moving at q / 10, white and correlated
    high = post[:, :j].sum(1) + post[:, 3 * j:3 * j + a].sum(1)
    assert low.mean() > high.mean() and low.mean() > 0.5
    true_vel = clean[:, -1] - clean[:, -2]
    _, vel1, _ = runtime.kalman_bank(obs, full, q, rs, still_q=sq, ar=ar)
    err = np.linalg.norm(vel - true_vel, axis=-1).mean()
    assert err < 0.9 * np.linalg.norm(vel1 - true_vel, axis=-1).mean()
    one = runtime.kalman_bank(obs, full, np.array([q]), rs, still_q=sq, ar=ar)
    for x, y in zip(one, runtime.kalman_bank(obs, full, q, rs, still_q=sq, ar=ar)):  # a (1,) q is the one q
        assert np.array_equal(x, y)


def _noisy_walkers(n=3000, sigma=0.1, seed=0):
    rng = np.random.default_rng(seed)
    t = np.arange(20)
    start, vel = rng.uniform(0, 10, (n, 1, 2)), rng.normal(0, 0.4, (n, 1, 2))
    clean = start + vel * t[None, :, None]
    obs = clean[:, :8] + rng.normal(0, sigma, (n, 8, 2))
    return {"obs_xy": obs, "obs_mask": np.ones((n, 8), bool), "fut_xy": clean[:, 8:], "fut_mask": np.ones((n, 12), bool)}


def test_fitted_kalman_beats_constant_velocity_on_jitter_and_is_exact_on_clean_lines():
    w = _noisy_walkers(sigma=0.1)
    q, r = baselines.fit_kalman(w)
    assert 0.02 < r < 0.5 and q < 1e-3  # straight lines: little process noise, r on the scale of the jitter
    def ade(p):
        return np.mean(np.linalg.norm(p - w["fut_xy"], axis=-1))

    kf = ade(baselines.kalman_cv(w["obs_xy"], w["obs_mask"], 12, q, r))
    cv = ade(baselines.constant_velocity(w["obs_xy"], w["obs_mask"], 12))
    assert kf < 0.35 * cv
    clean = _noisy_walkers(sigma=0.0)
    assert ade_clean(clean) < 1e-9


def ade_clean(w):
    q, r = baselines.fit_kalman(w)
    p = baselines.kalman_cv(w["obs_xy"], w["obs_mask"], 12, q, r)
    return float(np.max(np.abs(p - w["fut_xy"])))


# ------------------------------------------------------------------------------------ noise model


def test_white_and_ar1_noise_statistics():
    rng = np.random.default_rng(1)
    white = noise.position_noise((400, 300), 2.5, noise.Level(white_sigma_m=0.1), rng)
    assert abs(white.std() - 0.1) < 0.002 and abs(np.corrcoef(white[1:, :, 0].ravel(), white[:-1, :, 0].ravel())[0, 1]) < 0.02
    ar = noise.position_noise((400, 300), 2.5, noise.Level(ar_sigma_m=0.1, ar_tau_s=1.0), rng)
    phi = np.exp(-1 / 2.5)  # 0.4 s steps, 1 s correlation time
    assert abs(ar.std() - 0.1) < 0.004  # stationary from the first frame
    assert abs(ar[0].std() - 0.1) < 0.01
    assert abs(np.corrcoef(ar[1:, :, 0].ravel(), ar[:-1, :, 0].ravel())[0, 1] - phi) < 0.01


def test_perturb_positions_touches_present_entries_only():
    xy = np.full((5, 3, 2), np.nan)
    mask = np.zeros((5, 3), bool)
    mask[1:4, 0] = mask[:, 2] = True
    xy[mask] = 1.0
    out = noise.perturb_positions(xy, mask, 2.5, noise.Level(white_sigma_m=0.2), np.random.default_rng(0))
    assert np.isnan(out[~mask]).all() and (out[mask] != 1.0).all()
    same = noise.perturb_positions(xy, mask, 2.5, noise.Level(p_missing=0.3), np.random.default_rng(0))
    assert np.array_equal(same, xy, equal_nan=True)


def test_history_mask_and_own_motion_features_hand_computed():
    w = {"obs_mask": np.ones((2, 5), bool), "obs_xy": np.ones((2, 5, 2), np.float32),
         "ctx": np.arange(2 * 5 * 10, dtype=np.float32).reshape(2, 5, 10)}
    new = np.array([[True, False, True, True, True], [False, False, False, True, True]])
    out = noise.apply_history(w, new, prev_missing=np.array([False, True]))
    # window 0: step 2 follows the hole at 1 -> own motion (cols 0-4) 0; steps 0, 3, 4 keep theirs
    np.testing.assert_array_equal(out["ctx"][0, 2, :5], 0)
    np.testing.assert_array_equal(out["ctx"][0, 2, 5:], w["ctx"][0, 2, 5:])  # the scene's clustering stays
    np.testing.assert_array_equal(out["ctx"][0, [0, 3, 4]], w["ctx"][0, [0, 3, 4]])
    np.testing.assert_array_equal(out["ctx"][0, 1], 0)
    # window 1: history of 2, its first kept step has no previous step
    np.testing.assert_array_equal(out["ctx"][1, 3, :5], 0)
    np.testing.assert_array_equal(out["ctx"][1, 4], w["ctx"][1, 4])
    assert (out["obs_xy"][~new] == 0).all() and np.array_equal(out["obs_mask"], new)
    m, prev = noise.history_mask(np.ones((4000, 8), bool), noise.Level(p_missing=0.25), np.random.default_rng(0))
    assert m[:, -1].all() and abs(1 - m[:, :-1].mean() - 0.25) < 0.01 and abs(prev.mean() - 0.25) < 0.03
    m2, prev2 = noise.history_mask(np.ones((3, 8), bool), noise.Level(history=3), np.random.default_rng(0))
    assert (m2.sum(1) == 3).all() and m2[:, -3:].all() and prev2.all()


def test_bad_levels_are_refused():
    for bad in (noise.Level(white_sigma_m=-0.1), noise.Level(p_missing=1.0), noise.Level(history=1),
                noise.Level(ar_sigma_m=0.1, ar_tau_s=0.0)):
        with pytest.raises(ValueError, match="noise: "):
            noise.check_level(bad, 8)
    with pytest.raises(ConfigError, match=r"^config noise.copies must be >= 0, got -1$"):  # the config's rules: schema
        validate_section(NoiseConfig(copies=-1))


def _scene(smoke_tracks, smoke_cfg):
    tracks, _ = smoke_tracks
    df = tracks[tracks["scene"] == sorted(tracks["scene"].unique())[0]]
    return prep.scene_grid(df, smoke_cfg.data.rate_hz, "s")


def test_perturbed_windows_keep_the_windows_and_the_futures(smoke_tracks, smoke_cfg):
    xy, mask, ids, times = _scene(smoke_tracks, smoke_cfg)
    cfg = smoke_cfg.data
    clean = prep.scene_windows(xy, mask, ids, times, cfg)
    same = prep.scene_windows(xy, mask, ids, times, cfg, perturb=noise.Perturbation(noise.Level(), None))
    for k in clean:
        np.testing.assert_array_equal(same[k], clean[k])
    level = noise.Level(white_sigma_m=0.1, p_missing=0.3)
    a = prep.scene_windows(xy, mask, ids, times, cfg, perturb=noise.Perturbation.for_scene(level, 0, 1))
    b = prep.scene_windows(xy, mask, ids, times, cfg, perturb=noise.Perturbation.for_scene(level, 0, 1))
    for k in ("fut_xy", "fut_mask", "agent_id", "t_last", "label", "label_score"):
        np.testing.assert_array_equal(a[k], clean[k])  # same windows, clean targets and labels
    for k in a:
        np.testing.assert_array_equal(a[k], b[k])  # seeded
    assert a["obs_mask"][:, -1].all() and a["obs_mask"].sum() < clean["obs_mask"].sum()
    both = a["obs_mask"] & clean["obs_mask"]
    err = np.linalg.norm(a["obs_xy"] - clean["obs_xy"], axis=-1)[both]
    assert 0.08 < np.sqrt(np.mean(err ** 2)) / np.sqrt(2) < 0.12  # white 0.1 m per axis
    assert not np.allclose(a["nbr"][a["nbr_mask"]], clean["nbr"][clean["nbr_mask"]])  # the neighbours are perturbed too


def test_augmentation_adds_replicas_to_train_and_val_only(smoke_tracks, smoke_cfg, smoke_splits):
    tracks, kinds = smoke_tracks
    nz = NoiseConfig(copies=2, white_sigma_m=0.2, p_missing=0.3, short_history=0.5)
    aug = prep.prepare(tracks, smoke_cfg.data, "simulated", kinds, noise_cfg=nz)
    for split in ("train", "val"):
        assert aug[split][0]["label"].shape[0] == 3 * smoke_splits[split][0]["label"].shape[0]
        np.testing.assert_array_equal(np.sort(aug[split][0]["fut_xy"][:, :, 0].ravel()),
                                      np.sort(np.tile(smoke_splits[split][0]["fut_xy"][:, :, 0].ravel(), 3)))
    for k, v in aug["test"][0].items():
        np.testing.assert_array_equal(v, smoke_splits["test"][0][k])


def test_clean_short_histories_cut_the_clean_copy_only(smoke_tracks, smoke_cfg, smoke_splits):
    tracks, kinds = smoke_tracks
    nz = NoiseConfig(copies=1, white_sigma_m=0.2, clean_short_history=0.5)
    aug = prep.prepare(tracks, smoke_cfg.data, "simulated", kinds, noise_cfg=nz)
    clean = smoke_splits["train"][0]
    n = clean["label"].shape[0]
    got = aug["train"][0]
    # the clean copy comes first in every scene: find its windows by their (clean) futures
    first = np.concatenate([np.flatnonzero(got["scene"] == s)[:int(np.sum(clean["scene"] == s))]
                            for s in np.unique(clean["scene"])])
    assert got["label"].shape[0] == 2 * n and first.size == n
    before, after = clean["obs_mask"].sum(1), got["obs_mask"][first].sum(1)
    cut = after < before
    assert 0.35 < cut.mean() < 0.65 and np.all(after[cut] >= 2) and np.all(after[cut] <= clean["obs_mask"].shape[1] - 1)
    kept = got["obs_mask"][first]
    np.testing.assert_array_equal(got["obs_xy"][first][kept], clean["obs_xy"][kept])  # positions untouched
    np.testing.assert_array_equal(got["fut_xy"][first], clean["fut_xy"])
    for k, v in aug["test"][0].items():
        np.testing.assert_array_equal(v, smoke_splits["test"][0][k])
    assert noise.clean_copy(NoiseConfig(copies=1), 0) is None
    with pytest.raises(ConfigError, match=r"^config noise.clean_short_history must be in \[0.0, 1.0\], got 1.5$"):
        validate_section(NoiseConfig(copies=1, clean_short_history=1.5))


def test_standing_replica_adds_still_people_to_train_and_val(smoke_tracks, smoke_cfg, smoke_splits):
    tracks, kinds = smoke_tracks
    nz = NoiseConfig(copies=1, white_sigma_m=0.2, p_off=1.0, standing=0.3)  # p_off 1: every replica clean
    aug = prep.prepare(tracks, smoke_cfg.data, "simulated", kinds, noise_cfg=nz)
    plain = prep.prepare(tracks, smoke_cfg.data, "simulated", kinds,
                         noise_cfg=NoiseConfig(copies=1, white_sigma_m=0.2, p_off=1.0))
    for split in ("train", "val"):
        got, base = aug[split][0], plain[split][0]
        n = base["label"].shape[0]
        extra = got["label"].shape[0] - n
        assert extra > 0
        # the windows of the clean copy and the replica come first in every scene, unchanged
        firsts = np.sort(np.concatenate([np.flatnonzero(got["scene"] == s)[:int(np.sum(base["scene"] == s))]
                                         for s in np.unique(base["scene"])]))
        for k in base:
            np.testing.assert_array_equal(got[k][firsts], base[k])
        still = np.setdiff1d(np.arange(got["label"].shape[0]), firsts)
        assert still.size == extra
        w = {k: v[still] for k, v in got.items()}
        present = w["obs_xy"][:, -1]
        # a standing person: every observed and future position is the present one (clean here), the futures masked alike
        np.testing.assert_array_equal(np.where(w["obs_mask"][..., None], w["obs_xy"], present[:, None]),
                                      np.broadcast_to(present[:, None], w["obs_xy"].shape))
        np.testing.assert_array_equal(np.where(w["fut_mask"][..., None], w["fut_xy"], present[:, None]),
                                      np.broadcast_to(present[:, None], w["fut_xy"].shape))
        # about 30 % of the people of every scene, each with the windows it has in the recorded scene
        for s in np.unique(w["scene"]):
            people = np.unique(base["agent_id"][base["scene"] == s])
            standing_ids = np.unique(w["agent_id"][w["scene"] == s])
            assert set(standing_ids) <= set(people) and len(standing_ids) <= round(0.3 * len(people)) + 1
            for a in standing_ids:
                assert np.sum((w["scene"] == s) & (w["agent_id"] == a)) == np.sum(
                    (base["scene"] == s) & (base["agent_id"] == a)) // 2  # base: clean copy + replica
    for k, v in aug["test"][0].items():  # the test split is never augmented
        np.testing.assert_array_equal(v, smoke_splits["test"][0][k])
    again = prep.prepare(tracks, smoke_cfg.data, "simulated", kinds, noise_cfg=nz)
    for k in aug["train"][0]:
        np.testing.assert_array_equal(again["train"][0][k], aug["train"][0][k])  # seeded
    assert noise.standing_replica(NoiseConfig(copies=1), 0) is None and noise.standing_replica(
        NoiseConfig(copies=0, standing=0.5), 0) is None
    with pytest.raises(ConfigError, match=r"^config noise.standing must be in \[0.0, 1.0\], got 1.5$"):
        validate_section(NoiseConfig(copies=1, standing=1.5))


def test_standing_rows_freeze_the_chosen_people_only():
    rows = prep.SceneRows(name="s", frame=np.array([0, 0, 1, 1, 2]), agent=np.array([0, 1, 0, 1, 1]),
                          x=np.array([0.0, 5.0, 1.0, 6.0, 7.0]), y=np.array([0.0, 1.0, 0.5, 1.0, 1.0]),
                          ids=np.array([10, 20]), k0=0, n_frames=3, rate_hz=2.5, origin=(0.0, 0.0),
                          first=np.array([0, 0]), last=np.array([1, 2]))
    out, ids = prep.standing_rows(rows, 0.5, np.random.default_rng(3))
    assert ids.shape == (1,)
    a = int(np.flatnonzero(rows.ids == ids[0])[0])
    mine, other = rows.agent == a, rows.agent != a
    assert np.unique(out.x[mine]).size == 1 and np.unique(out.y[mine]).size == 1
    assert out.x[mine][0] in rows.x[mine] and out.y[mine][0] in rows.y[mine]
    np.testing.assert_array_equal(out.x[other], rows.x[other])
    np.testing.assert_array_equal(out.frame, rows.frame)
    assert rows.x.tolist() == [0.0, 5.0, 1.0, 6.0, 7.0]  # the input is not changed
    none, no_ids = prep.standing_rows(rows, 0.0, np.random.default_rng(0))
    assert no_ids.size == 0 and np.array_equal(none.x, rows.x)


def test_kalman_model_fits_its_filter_on_the_training_split(smoke_splits):
    arrays, _ = smoke_splits["train"]
    norm = normalize.fit(arrays, True, cv_base="kalman")
    q, r = normalize.fit_kalman(arrays["obs_xy"], arrays["obs_mask"], arrays["fut_xy"], arrays["fut_mask"])
    assert norm["kf_q"].shape == (1,) and np.isclose(norm["kf_q"][0], q, rtol=1e-6) and np.isclose(norm["kf_r"][0], r,
                                                                                                    rtol=1e-6)
    base = normalize.base_prediction(arrays["obs_xy"], arrays["ctx"], 3, True, arrays["obs_mask"], "kalman", (q, r))
    def ade(p):
        return np.mean(np.linalg.norm(p - arrays["fut_xy"], axis=-1)[arrays["fut_mask"]])

    last = normalize.base_prediction(arrays["obs_xy"], arrays["ctx"], 3, True)
    assert ade(base) <= ade(last) + 1e-6  # the fit can always recover (nearly) the last-step extrapolation


# ------------------------------------------------------------------------------------ robustness


def test_versus_baselines_hand_computed():
    from eval import robustness as R

    rows = []
    for scene, vals in (("a", {"constant velocity (last step)": (1.0, 2.0), "constant velocity (mean)": (0.8, 2.2),
                               "Kalman filter": (0.9, 1.6), "m": (0.72, 1.2)}),
                        ("b", {"constant velocity (last step)": (1.0, 2.0), "constant velocity (mean)": (1.0, 2.0),
                               "Kalman filter": (1.0, 2.0), "m": (0.95, 2.1)})):
        for method, (a, f) in vals.items():
            rows.append({"dataset": "ethucy", "scene": scene, "level": "clean", "method": method, "ADE": a, "FDE": f})
    vs = R.versus_baselines(pd.DataFrame(rows))
    r = vs.iloc[0]
    # AVG: baselines (1.0, 2.0), (0.9, 2.1), (0.95, 1.8) -> best 0.9 / 1.8; model 0.835 / 1.65
    assert np.isclose(r["ADE gain"], 1 - 0.835 / 0.9) and np.isclose(r["FDE gain"], 1 - 1.65 / 1.8)
    assert np.isclose(r["worst scene gain"], 1 - 2.1 / 2.0)  # scene b, FDE
    with pytest.raises(ValueError, match="DATASET:NAME=PATH"):
        R.parse_model("robot=runs/x")


@pytest.mark.slow
def test_robustness_baselines_on_thor(tmp_path):
    if not (SHARED / "thor_cliff").is_dir():
        pytest.skip(f"shared THÖR data not found at {SHARED / 'thor_cliff'}")
    from eval import robustness as R

    assert R.main(["--data", str(SHARED), "--datasets", "thor", "--seeds", "1", "--out", str(tmp_path),
                   "--no-progress"]) == 0
    df = pd.read_csv(tmp_path / "robustness.csv")
    assert len(df) == len(R.LEVELS) * (len(R.BASELINES) + len(R.SHOWN)) and (tmp_path / "robustness.png").stat().st_size > 10000
    cv = df[df["method"] == R.BASELINES[0]].set_index("level")["ADE"]
    assert cv["white 0.20 m"] > 2 * cv["clean"]  # the last-step extrapolation amplifies jitter
    assert np.isclose(cv["history 2"], cv["clean"])  # two steps are all it uses
    kf = df[df["method"] == "Kalman filter"].set_index("level")["ADE"]
    assert (kf[["white 0.05 m", "white 0.10 m", "white 0.20 m"]] < cv[["white 0.05 m", "white 0.10 m",
                                                                       "white 0.20 m"]]).all()
    # the adaptive bank, never told the level: within 10 % of the filter fitted at each level, and of
    # the last step on clean tracks
    ad = df[df["method"] == R.ADAPTIVE].set_index("level")["ADE"]
    assert (ad[["white 0.05 m", "white 0.10 m", "white 0.20 m"]] < 1.1 * kf[["white 0.05 m", "white 0.10 m",
                                                                             "white 0.20 m"]]).all()
    assert ad["clean"] < 1.1 * cv["clean"]
    # the standing hypotheses: far better on the standing people under jitter, within 5 % on everyone
    still = df[df["method"] == R.ADAPTIVE_STILL].set_index("level")
    ad_all = df[df["method"] == R.ADAPTIVE].set_index("level")
    assert (still["ADE"] < 1.05 * ad_all["ADE"]).all()
    assert (still["ADE standing"] <= ad_all["ADE standing"] + 1e-9).all()
    assert still.loc["white 0.10 m", "ADE standing"] < 0.7 * ad_all.loc["white 0.10 m", "ADE standing"]
    # --levels: a subset draws the noise of the whole grid (streams keyed by the level's place in ALL_LEVELS), and
    # the extra level beyond the grid: a fresh track in a jittery scene, where two steps extrapolate the jitter
    sub = tmp_path / "sub"
    assert R.main(["--data", str(SHARED), "--datasets", "thor", "--seeds", "1", "--out", str(sub), "--no-progress",
                   "--levels", "white 0.10 m; white 0.10 m, history 2"]) == 0
    part = pd.read_csv(sub / "robustness.csv")
    assert set(part["level"]) == {"white 0.10 m", "white 0.10 m, history 2"}
    both = part[part["level"] == "white 0.10 m"].set_index("method")["ADE"]
    whole = df[df["level"] == "white 0.10 m"].set_index("method")["ADE"]
    np.testing.assert_array_equal(both.sort_index().to_numpy(), whole.sort_index().to_numpy())
    fresh = part[part["level"] == "white 0.10 m, history 2"].set_index("method")["ADE"]
    assert fresh[R.BASELINES[0]] > 1.5 * cv["history 2"]


def test_robustness_refuses_unknown_levels(capsys):
    from eval import robustness as R

    assert R.main(["--datasets", "thor", "--levels", "clean; white 0.3 m", "--data", str(ROOT)]) == 2
    assert "--levels: unknown ['white 0.3 m']" in capsys.readouterr().err


def test_multi_source_and_eth_ucy_all():
    if not (SHARED / "eth_ucy").is_dir():
        pytest.skip(f"shared ETH/UCY data not found at {SHARED / 'eth_ucy'}")
    from data_prep.load import eth_ucy_all

    train = eth_ucy_all(SHARED / "eth_ucy", "train")
    assert [f.name for f in train] == sorted(f.name for f in train) and len(train) == 8
    assert {f.stem.rsplit("_", 1)[0] for f in train} == {
        "biwi_eth", "biwi_hotel", "crowds_zara01", "crowds_zara02", "crowds_zara03", "students001", "students003",
        "uni_examples"}


def test_multi_source_concatenates_the_sources_splits():
    if not (SHARED / "thor_cliff").is_dir() or not (SHARED / "thor_magni_sc5").is_dir():
        pytest.skip(f"shared THÖR / THÖR-MAGNI data not found under {SHARED}")
    from configs.schema import DataConfig
    from data_prep.load import prepare_raw

    thor = {"source": "thor", "path": str(SHARED / "thor_cliff")}
    magni = {"source": "magni", "path": str(SHARED / "thor_magni_sc5" / "Scenario_5.csv"), "options": {"ids": "agent"}}
    quiet = dict(log=lambda m: None)
    both = prepare_raw(DataConfig(source="multi", options={"sources": [thor, magni]}), **quiet)
    alone = [prepare_raw(DataConfig(source=e["source"], path=e["path"], options=e.get("options", {})), **quiet)
             for e in (thor, magni)]
    for split in ("train", "val", "test"):
        a, meta = both[split]
        n0 = alone[0][split][0]["label"].shape[0]
        assert a["label"].shape[0] == n0 + alone[1][split][0]["label"].shape[0]
        np.testing.assert_array_equal(a["fut_xy"][:n0], alone[0][split][0]["fut_xy"])
        np.testing.assert_array_equal(a["fut_xy"][n0:], alone[1][split][0]["fut_xy"])
        assert a["scene"][n0:].min() >= len(alone[0][split][1]["scenes"])  # scene indices offset per source
        assert not meta["test_is_val"] and meta["scenes"][0].startswith("0:")
    with pytest.raises(ValueError, match="needs 'source' and 'path'"):
        prepare_raw(DataConfig(source="multi", options={"sources": [{"path": "x"}]}), **quiet)


def test_standing_windows_hand_computed():
    from eval import robustness as R

    t = np.arange(12.0)[None, :, None]
    fut = np.concatenate([np.zeros((1, 12, 2)), 0.1 * t * [1.0, 0.0], 0.04 * t * [0.0, 1.0], 0.04 * t * [1.0, 0.0]])
    mask = np.ones((4, 12), bool)
    mask[3, 6:] = False  # 0.04 m/step for 5 steps then missing: 0.1 m/s at 2.5 Hz, standing
    # net speeds at 2.5 Hz: 0, 0.25, 0.10, 0.10 m/s
    np.testing.assert_array_equal(R.standing({"fut_xy": fut, "fut_mask": mask}, 2.5), [True, False, True, True])
    np.testing.assert_array_equal(R.standing({"fut_xy": fut, "fut_mask": mask}, 10.0), [True, False, False, False])
    # a walker who comes back to the start stands by this rule (net, not path, speed): the rule scores the
    # future that a standing person's noise would be extrapolated against
    back = np.concatenate([0.1 * t[:, :6], 0.1 * (11 - t[:, 6:])], axis=1) * [1.0, 0.0]
    assert R.standing({"fut_xy": back, "fut_mask": np.ones((1, 12), bool)}, 2.5)[0]


def test_robot_ablation_configs_change_what_they_say():
    from configs import schema as config_lib

    root = ROOT / "configs"
    best = config_lib.to_dict(config_lib.load(root / "robot_ethucy.py"))
    layers = ("model", "lstm_layers")
    speed = {("train", "speed_scale"), layers}
    clip = {("model", "ctx_clip")} | speed
    still_average = {("model", "still_average")} | clip
    standing = {("noise", "standing")} | still_average
    scene = ("model", "scene_noise")
    slow = ("model", "slow_filter")
    ar = {("model", "ar_filter"), slow, scene} | standing  # the second process-noise level needs the correlated-noise hypotheses
    still = {("model", "still_filter")} | ar  # and they need the standing ones
    expected = {"kalman": {("model", "cv_base"), ("model", "smooth_inputs"), ("noise", "p_off"), ("noise", "short_history"),
                           ("noise", "clean_short_history")} | still,
                "kalman_p_off": {("model", "cv_base"), ("model", "smooth_inputs"), ("noise", "clean_short_history")} | still,
                "mix": {("model", "cv_base"), ("model", "smooth_inputs"), ("noise", "clean_short_history")} | still,
                "adaptive": {("model", "smooth_inputs"), ("noise", "clean_short_history")} | still,
                "adaptive_smooth": {("noise", "clean_short_history")} | still,
                "adaptive_smooth_short": still,
                "adaptive_still": ar,
                "adaptive_still_ar": {slow, scene} | standing,
                "adaptive_still_ar_slow": {scene} | standing,
                "adaptive_still_ar_slow_scene": standing,
                "adaptive_still_ar_slow_scene_standing": still_average,
                "adaptive_still_ar_slow_scene_standing_average": clip,
                "adaptive_still_ar_slow_scene_standing_average_clip": speed,
                "adaptive_still_ar_slow_scene_standing_average_clip_speed": {layers}}
    assert sorted(p.stem for p in (root / "robot_ablation").glob("*.py")) == sorted(expected)
    for name, fields in expected.items():
        cfg = config_lib.to_dict(config_lib.load(root / "robot_ablation" / f"{name}.py"))
        changed = {(sec, k) for sec in best if isinstance(best[sec], dict) for k in best[sec] if cfg[sec][k] != best[sec][k]}
        assert changed == fields, name
    robot = config_lib.load(root / "robot.py")
    assert robot.model == config_lib.load(root / "robot_ethucy.py").model and robot.noise.copies == 2


def test_kalman_fast_path_is_bitwise_the_general_one():
    w = _noisy_walkers(200, sigma=0.1, seed=7)
    xy = w["obs_xy"]
    q = np.full(200, 1e-3)
    r = np.repeat(np.asarray(runtime.KF_BANK_R[:4]), 50)
    fast = runtime.cv_kalman(xy, w["obs_mask"], q, r, loglik=True, sequence=True)
    general = runtime.cv_kalman(xy, w["obs_mask"], q, r, loglik=True, sequence=True, fast=False)
    for a, b in zip(fast, general):
        np.testing.assert_array_equal(a, b)
    for scalar in ((1e-3, 0.1), (0.0, 1.0)):
        np.testing.assert_array_equal(np.asarray(runtime.cv_kalman(xy, w["obs_mask"], *scalar)),
                                      np.asarray(runtime.cv_kalman(xy, w["obs_mask"], *scalar, fast=False)))


def test_ar_bank_fast_path_is_bitwise_the_general_one():
    # the robot's tick (every step valid) updates only the states per window, with the covariances and gains of each
    # hypothesis computed once (runtime._ar_gains, cached): bitwise the per-row recursion of the general path
    rs = np.asarray(runtime.KF_BANK_R, np.float32)
    ar = runtime.ar_hypotheses(2.5)
    for n, t, q in ((1, 8, [1e-3, 1e-4]), (40, 8, [1e-3, 1e-4]), (13, 3, [2e-3]), (5, 2, [1e-3, 1e-4])):
        w = _noisy_walkers(n, sigma=0.1, seed=n + t)
        xy = w["obs_xy"][:, -t:].astype(np.float32) * np.float32(3.0)
        mask = np.ones((n, t), bool)
        q32 = np.asarray(q, np.float32)
        for sequence in (False, True):
            kw = dict(sequence=sequence, still_q=np.float32(1e-3), ar=ar)
            fast = runtime.kalman_bank(xy, mask, q32, rs, **kw)
            again = runtime.kalman_bank(xy, mask, q32, rs, **kw)  # from the cache
            general = runtime.kalman_bank(xy, mask, q32, rs, fast=False, **kw)
            assert len(fast) == len(general) == (5 if sequence else 3)
            for a, b, c in zip(fast, again, general):
                assert a.dtype == np.float32 and a.shape == c.shape
                np.testing.assert_array_equal(a, c)
                np.testing.assert_array_equal(b, c)
    # another set of hypotheses is another cache entry, not the first one's gains
    xy = _noisy_walkers(6, sigma=0.2, seed=3)["obs_xy"].astype(np.float32)
    mask = np.ones((6, 8), bool)
    for r in (rs, rs * np.float32(2.0)):
        kw = dict(still_q=np.float32(1e-3), ar=ar)
        for a, b in zip(runtime.kalman_bank(xy, mask, np.float32(1e-3), r, **kw),
                        runtime.kalman_bank(xy, mask, np.float32(1e-3), r, fast=False, **kw)):
            np.testing.assert_array_equal(a, b)


def test_still_fast_path_is_bitwise_the_general_one():
    w = _noisy_walkers(200, sigma=0.1, seed=9)
    r = np.repeat(np.asarray(runtime.KF_BANK_R[:4]), 50)
    fast = runtime.still_kalman(w["obs_xy"], w["obs_mask"], 1e-3, r, sequence=True)
    general = runtime.still_kalman(w["obs_xy"], w["obs_mask"], 1e-3, r, sequence=True, fast=False)
    for a, b in zip(fast, general):
        np.testing.assert_array_equal(a, b)
