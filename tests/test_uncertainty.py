"""eval/uncertainty.py: the mixture metrics against hand-computed values, scipy's Gaussian and their own draws."""
from __future__ import annotations

import numpy as np
import pytest
from scipy import stats

from eval import metrics
from eval import uncertainty as u


def _spd(rng, shape):
    a = rng.normal(size=shape + (2, 2))
    return a @ np.swapaxes(a, -1, -2) + 0.1 * np.eye(2)


def test_gaussian_and_mixture_logpdf_match_scipy():
    rng = np.random.default_rng(0)
    x, mean, cov = rng.normal(size=(5, 2)), rng.normal(size=(5, 2)), _spd(rng, (5,))
    want = [stats.multivariate_normal(mean[i], cov[i]).logpdf(x[i]) for i in range(5)]
    np.testing.assert_allclose(u.gaussian_logpdf(x, mean, cov), want, rtol=1e-12)
    assert u.gaussian_logpdf(np.zeros(2), np.zeros(2), np.eye(2)) == pytest.approx(-np.log(2 * np.pi))
    w = np.array([0.3, 0.7, 0.0])
    means, covs = rng.normal(size=(3, 2)), _spd(rng, (3,))
    want = np.log(sum(w[k] * stats.multivariate_normal(means[k], covs[k]).pdf(x[0]) for k in range(3)))
    assert u.mixture_logpdf(x[0], w, means, covs) == pytest.approx(want, rel=1e-12)
    # two equal components are the single Gaussian
    same = u.mixture_logpdf(x, np.full((5, 2), 0.5), np.stack([mean, mean], 1), np.stack([cov, cov], 1))
    np.testing.assert_allclose(same, u.gaussian_logpdf(x, mean, cov), rtol=1e-12)


def test_best_of_k_by_hand():
    fut = np.zeros((2, 2, 2))
    means = np.zeros((2, 3, 2, 2))
    means[0, 0] = [[1, 0], [1, 0]]   # errors 1, 1   (ADE sum 2, FDE 1)
    means[0, 1] = [[0, 0], [3, 0]]   # errors 0, 3   (ADE sum 3, FDE 3)
    means[0, 2] = [[2, 0], [0.5, 0]]  # errors 2, .5 (ADE sum 2.5, FDE .5)
    means[1, :] = [[4, 0], [4, 0]]
    mask = np.array([[True, True], [True, False]])
    got = u.best_of_k(means, fut, mask)
    assert got["ADE"] == (2.0 + 4.0, 3) and got["FDE"] == (0.5, 1)  # ADE best: mode 0; FDE best: mode 2
    one = u.best_of_k(means[:, :1], fut, mask)
    assert one["ADE"] == pytest.approx(metrics.ade(means[:, 0], fut, mask)) and one["FDE"] == metrics.fde(means[:, 0], fut, mask)
    assert u.most_likely(np.array([[0.2, 0.5, 0.3], [0.5, 0.5, 0.0]]), means)[0].tolist() == means[0, 1].tolist()
    assert u.most_likely(np.array([[0.2, 0.5, 0.3], [0.5, 0.5, 0.0]]), means)[1].tolist() == means[1, 0].tolist()


def test_nll_by_hand():
    fut = np.zeros((1, 2, 2))
    means = np.zeros((1, 1, 2, 2))
    covs = np.broadcast_to(np.eye(2), (1, 1, 2, 2, 2)).copy()
    covs[0, 0, 1] *= 4.0  # second step: variance 4 per axis
    s, c = u.nll(np.ones((1, 1)), means, covs, fut, np.array([[True, True]]))
    assert c == 2 and s == pytest.approx(np.log(2 * np.pi) + np.log(2 * np.pi * 4))
    s, c = u.nll(np.ones((1, 1)), means, covs, fut, np.array([[False, True]]))
    assert c == 1 and s == pytest.approx(np.log(2 * np.pi * 4))


def test_coverage_and_area_of_one_gaussian_exact():
    alpha = np.array([0.5, 0.9])
    assert u.chi2_radius2(alpha) == pytest.approx(stats.chi2(2).ppf(alpha), rel=1e-12)
    # true points on the 0.5 / 0.9 ellipses' inside and outside, anisotropic covariance
    cov = np.array([[4.0, 0.0], [0.0, 1.0]])
    r5, r9 = np.sqrt(u.chi2_radius2(0.5)), np.sqrt(u.chi2_radius2(0.9))
    fut = np.array([[[0.99 * r5 * 2, 0]], [[1.01 * r5 * 2, 0]], [[0, 0.99 * r9]], [[0, 1.01 * r9]]])
    got = u.coverage(np.ones((4, 1)), np.zeros((4, 1, 1, 2)), np.broadcast_to(cov, (4, 1, 1, 2, 2)), fut,
                     np.ones((4, 1), bool), levels=(0.5, 0.9))
    assert got["covered"][:, 0].tolist() == [1, 3] and got["count"].tolist() == [4]
    np.testing.assert_allclose(got["area"][:, 0] / 4, np.pi * u.chi2_radius2(alpha) * 2.0, rtol=1e-12)


def test_mixture_coverage_is_calibrated_on_its_own_draws_and_matches_the_exact_case():
    rng = np.random.default_rng(1)
    n, p = 1500, 2
    w = np.tile([0.25, 0.75], (n, 1))
    means = np.zeros((n, 2, p, 2))
    means[:, 1] = [3.0, 0.0]
    covs = np.broadcast_to(np.diag([1.0, 0.25]), (n, 2, p, 2, 2)).copy()
    comp = (rng.random(n) < 0.75).astype(int)
    fut = means[np.arange(n), comp] + rng.normal(size=(n, p, 2)) * [1.0, 0.5]
    got = u.coverage(w, means, covs, fut, np.ones((n, p), bool), levels=(0.5, 0.9, 0.95), samples=256)
    np.testing.assert_allclose(got["covered"] / got["count"], [[0.5] * p, [0.9] * p, [0.95] * p], atol=0.03)
    # a mixture of two equal components: the Monte Carlo path agrees with the exact one-Gaussian region
    one = u.coverage(np.ones((n, 1)), means[:, :1], covs[:, :1], fut, np.ones((n, p), bool))
    two = u.coverage(np.full((n, 2), 0.5), np.repeat(means[:, :1], 2, 1), np.repeat(covs[:, :1], 2, 1), fut,
                     np.ones((n, p), bool), samples=256)
    np.testing.assert_allclose(two["covered"] / n, one["covered"] / n, atol=0.03)
    np.testing.assert_allclose(two["area"] / n, one["area"] / n, rtol=0.05)
    again = u.coverage(w[:50], means[:50], covs[:50], fut[:50], np.ones((50, p), bool), samples=64, seed=3)
    same = u.coverage(w[:50], means[:50], covs[:50], fut[:50], np.ones((50, p), bool), samples=64, seed=3)
    assert np.array_equal(again["covered"], same["covered"]) and np.array_equal(again["area"], same["area"])


def _turned(cov_local, h):
    r = np.array([[h[0], -h[1]], [h[1], h[0]]])  # columns: heading, its left normal
    return r @ cov_local @ r.T


def test_cv_gaussian_fits_the_spread_in_the_heading_frame():
    rng = np.random.default_rng(2)
    n, t_obs, t_pred = 4000, 3, 4
    ang = rng.uniform(-np.pi, np.pi, n)
    h = np.stack([np.cos(ang), np.sin(ang)], -1)
    obs = np.stack([h * (k - t_obs + 1) * 0.5 for k in range(t_obs)], axis=1)  # 0.5 m per step along h
    steps = np.arange(1, t_pred + 1)[None, :, None]
    noise_local = rng.normal(size=(n, t_pred, 2)) * np.array([0.3, 0.1]) * np.sqrt(steps)  # along, across
    normal = np.stack([-h[:, 1], h[:, 0]], -1)
    fut = obs[:, -1:] + steps * 0.5 * h[:, None] + noise_local[..., :1] * h[:, None] + noise_local[..., 1:] * normal[:, None]
    mask = np.ones((n, t_pred), bool)
    obs_mask = np.ones((n, t_obs), bool)
    cov = u.fit_cv_gaussian(obs, obs_mask, fut, mask)
    k = np.arange(1, t_pred + 1)
    np.testing.assert_allclose(cov[:, 0, 0], 0.09 * k, rtol=0.08)
    np.testing.assert_allclose(cov[:, 1, 1], 0.01 * k, rtol=0.08)
    assert np.abs(cov[:, 0, 1]).max() < 0.01
    w, means, covs = u.cv_gaussian(obs, obs_mask, cov)
    assert w.shape == (n, 1) and np.allclose(means[:, 0], obs[:, -1:] + steps * 0.5 * h[:, None], atol=1e-6)
    np.testing.assert_allclose(covs[0, 0], _turned(cov, h[0]), rtol=1e-6)  # h from the float32 baseline
    got = u.coverage(w, means, covs, fut, mask, levels=(0.5, 0.9))
    np.testing.assert_allclose(got["covered"] / got["count"], [[0.5] * t_pred, [0.9] * t_pred], atol=0.03)
