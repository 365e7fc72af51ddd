"""Metrics of several futures with probabilities and per-step 2-D Gaussians (a Gaussian mixture per step).

A prediction is (weights (N, K), means (N, K, P, 2), covs (N, K, P, 2, 2)): K futures (modes) per agent, each
with a probability (the weights sum to 1 over K) and, at each of the P future steps, a 2-D Gaussian. At step t
the predicted density of the agent's position is the mixture p_t(x) = sum_k w_k N(x; mean_kt, cov_kt). Every
metric is (sum, count) like eval/metrics.py (divide once, on the host); fut (N, P, 2) in metres and
fut_mask (N, P); masked steps never count.

  best-of-K ADE / FDE   per agent the smallest error over the K means (Social-GAN's convention: the best mode
                        for ADE and the best for FDE are chosen separately); ADE pooled over valid steps as in
                        eval/metrics.py, so K = 1 gives that ADE
  most likely           the mean of the mode with the largest weight: eval/metrics.py's metrics apply to it
  NLL                   -log p_t(true position) [nats, positions in metres], mean over valid steps
  coverage              the fraction of true positions inside the predicted alpha region, per horizon step:
                        the highest-density region {x: p_t(x) >= c} holding probability alpha. One Gaussian:
                        the ellipse of squared Mahalanobis radius -2 ln(1 - alpha) (the chi-square quantile of
                        2 degrees of freedom), exact. A mixture has no closed form: c is the (1 - alpha)
                        quantile of the density at `samples` points drawn from the mixture (seeded), and a true
                        position is inside when its density is >= c.
  sharpness             the area of the alpha region [m^2]: one Gaussian pi (-2 ln(1 - alpha)) sqrt(det cov);
                        a mixture, the importance-sampling estimate mean(1[p(s) >= c] / p(s)) over the same draws.

Written here with numpy: scipy.stats has the Gaussian density (the tests check against it) but no mixture
highest-density region or its area, and the robot's runtime must not need scipy.
"""
from __future__ import annotations

import numpy as np

# the mixture's density: one definition with the robot's numpy-only recalibration, which ranks its own outcomes
from export.robot.recalibrate import mixture_logpdf, mixture_terms  # noqa: F401

LEVELS = (0.5, 0.9, 0.95)  # the coverage levels the tables report
DIAGRAM_LEVELS = (0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 0.95)  # the reliability diagram's nominal levels


def chi2_radius2(alpha) -> np.ndarray:
    """Squared Mahalanobis radius of the alpha ellipse of a 2-D Gaussian: P(d^2 <= r^2) = 1 - exp(-r^2 / 2)."""
    return -2.0 * np.log1p(-np.asarray(alpha, np.float64))


def mahalanobis2(x, mean, cov) -> tuple:
    """(squared Mahalanobis distance, det cov) of 2-D points, broadcast over the leading axes."""
    d = np.asarray(x, np.float64) - np.asarray(mean, np.float64)
    c = np.asarray(cov, np.float64)
    a, b, e = c[..., 0, 0], c[..., 0, 1], c[..., 1, 1]
    det = a * e - b * b
    return (e * d[..., 0] ** 2 - 2.0 * b * d[..., 0] * d[..., 1] + a * d[..., 1] ** 2) / det, det


def gaussian_logpdf(x, mean, cov) -> np.ndarray:
    """log N(x; mean, cov) of 2-D points, broadcast over the leading axes; cov (..., 2, 2) positive definite."""
    m2, det = mahalanobis2(x, mean, cov)
    return -0.5 * m2 - 0.5 * np.log(det) - np.log(2.0 * np.pi)


def _steps(weights, means, covs):
    """(weights (N, P, K), means (N, P, K, 2), covs (N, P, K, 2, 2)): the mixture of each agent and step."""
    w = np.broadcast_to(np.asarray(weights, np.float64)[:, None, :], (means.shape[0], means.shape[2], means.shape[1]))
    return w, np.swapaxes(np.asarray(means, np.float64), 1, 2), np.swapaxes(np.asarray(covs, np.float64), 1, 2)


def best_of_k(means, fut, mask) -> dict:
    """{"ADE": (sum, count), "FDE": (sum, count)} of the best of the K means of each agent (means (N, K, P, 2))."""
    m = np.asarray(mask, bool)
    e = np.linalg.norm(np.asarray(means, np.float64) - np.asarray(fut, np.float64)[:, None], axis=-1)  # (N, K, P)
    e = np.where(m[:, None], e, 0.0)
    final = m[:, -1]
    return {"ADE": (float(e.sum(axis=2).min(axis=1).sum()), int(m.sum())),
            "FDE": (float(np.where(final, e[:, :, -1].min(axis=1), 0.0).sum()), int(final.sum()))}


def best_of_k_ade_fde(means, fut, mask) -> tuple:
    """(ADE, FDE) of each agent's closest mode (best_of_k's sums divided)."""
    s = best_of_k(means, fut, mask)
    return tuple(s[m][0] / max(s[m][1], 1) for m in ("ADE", "FDE"))


def most_likely(weights, means) -> np.ndarray:
    """(N, P, 2): each agent's mode of largest weight (the first of equal ones)."""
    k = np.argmax(np.asarray(weights), axis=1)
    return np.asarray(means)[np.arange(k.shape[0]), k]


def nll(weights, means, covs, fut, mask) -> tuple:
    """(sum of -log p_t(true position) over valid steps, their count)."""
    w, mu, c = _steps(weights, means, covs)
    lp = mixture_logpdf(fut, w, mu, c)  # (N, P)
    m = np.asarray(mask, bool)
    return float(-np.sum(np.where(m, lp, 0.0))), int(m.sum())


def _thresholds(w, mu, c, levels, samples: int, rng, with_draws: bool = False) -> tuple:
    """Per agent-step (N, P) and level: the log-density threshold c_alpha of the alpha region, and the region's
    area, from `samples` draws of each mixture (Monte Carlo; see the module docstring); with_draws: the threshold
    comes as (threshold, the draws' log-densities (N, P, S))."""
    n, p, k = w.shape
    cdf = np.cumsum(w, axis=-1)
    u = rng.random((n, p, samples))
    comp = np.minimum((u[..., None] > cdf[:, :, None, :]).sum(-1), k - 1)  # (N, P, S) drawn component
    z = rng.standard_normal((n, p, samples, 2))
    chol = np.linalg.cholesky(c)  # (N, P, K, 2, 2)
    sel = np.take_along_axis(chol, comp[..., None, None], axis=2)  # (N, P, S, 2, 2)
    x = np.take_along_axis(mu, comp[..., None], axis=2) + np.einsum("npsij,npsj->npsi", sel, z)
    terms = tuple(t[:, :, None] for t in mixture_terms(w, mu, c))  # per component once, broadcast over the draws
    lp = mixture_logpdf(x, None, None, None, terms)  # (N, P, S)
    thr = np.quantile(lp, [1.0 - a for a in levels], axis=-1).transpose(1, 2, 0)  # (N, P, L)
    inside = lp[..., None] >= thr[:, :, None, :]  # (N, P, S, L)
    area = np.mean(np.where(inside, np.exp(-lp)[..., None], 0.0), axis=2)  # (N, P, L)
    return ((thr, lp) if with_draws else thr), area


def _area_grid(lp_draws, levels) -> np.ndarray:
    """(..., L) the areas _thresholds gives at these levels, from one sort of the draws' log-densities (..., S)
    instead of a pass per level: the alpha region holds the m = S - ceil((S - 1)(1 - alpha)) densest draws (the
    draws at or above numpy's linearly interpolated (1 - alpha) quantile), its area the sum of their 1 / p over S."""
    s = lp_draws.shape[-1]
    desc = -np.sort(-lp_draws, axis=-1)
    cum = np.cumsum(np.exp(-desc), axis=-1) / s
    m = s - np.ceil((s - 1) * (1.0 - np.asarray(levels, np.float64)) - 1e-9).astype(int)  # (L,) 1..S
    return cum[..., np.clip(m, 1, s) - 1] * (m >= 1)


def coverage(weights, means, covs, fut, mask, levels=LEVELS, samples: int = 512, seed: int = 0,
             chunk: int | None = None) -> dict:
    """{"covered": (L, P) counts, "count": (P,), "area": (L, P) summed areas [m^2]} of the alpha regions at each
    level: exact for K = 1, else Monte Carlo with `samples` draws per agent-step (seeded; in chunks of agents)."""
    return summed(coverage_per_agent(weights, means, covs, fut, levels, samples, seed, chunk), mask)


CHUNK_ELEMENTS = 1 << 20  # agent-step-draw-component entries per Monte Carlo chunk: temporaries of ~8 MB, which stay
# in the allocator's reach (chunks of 256 agents at K = 20 made 250 MB temporaries and ran 4x slower, page faults)


# the levels at which coverage_per_agent(ranks=True) keeps each region's area, for the areas of recalibrated levels
# (eval/recalibration.py; linear in between): every 0.01, finer towards 1 where an over-confident model's
# recalibrated 90 and 95 % levels fall
AREA_GRID = tuple(np.round(np.concatenate([np.arange(1, 99) / 100.0, [0.99, 0.995, 0.999]]), 4).tolist())


def coverage_per_agent(weights, means, covs, fut, levels=LEVELS, samples: int = 512, seed: int = 0,
                       chunk: int | None = None, ranks: bool = False) -> dict:
    """{"inside": (N, P, L) bool, "area": (N, P, L) [m^2], "levels"}: whether each true position lies in each alpha
    region and the region's area, every agent-step (masked steps too; summed() leaves them out), so that groups of
    agents are summed without computing the regions again.

    ranks: also "rank" (N, P), the smallest level whose region holds the true position (the predicted probability of
    the region {x: p(x) >= p(true position)}; uniform on [0, 1] when the predictions are calibrated; for a mixture
    the fraction of the draws at least as dense, so that rank <= alpha is "inside" up to the draws' resolution), and
    "area_grid" (N, P, len(AREA_GRID)) float32, the region's area at each level of AREA_GRID. The draws are the
    same with and without it."""
    levels = tuple(float(a) for a in levels)
    n, k, p = np.asarray(means).shape[:3]
    if k == 1:
        m2, det = mahalanobis2(fut, np.asarray(means)[:, 0], np.asarray(covs)[:, 0])
        r2 = chi2_radius2(np.array(levels))
        out = {"inside": m2[..., None] <= r2, "area": np.pi * r2 * np.sqrt(det)[..., None], "levels": levels}
        if ranks:  # P(d^2 <= m^2) of the chi-square of 2 degrees of freedom
            out["rank"] = -np.expm1(-0.5 * m2)
            out["area_grid"] = (np.pi * chi2_radius2(np.array(AREA_GRID)) * np.sqrt(det)[..., None]).astype(np.float32)
        return out
    rng = np.random.default_rng(seed)
    chunk = chunk or max(1, CHUNK_ELEMENTS // (p * samples * k))  # agents a chunk (the draws depend on it: seeded)
    inside, area = np.zeros((n, p, len(levels)), bool), np.zeros((n, p, len(levels)))
    rank, grid = (np.zeros((n, p)), np.zeros((n, p, len(AREA_GRID)), np.float32)) if ranks else (None, None)
    for lo in range(0, n, chunk):
        sl = slice(lo, min(lo + chunk, n))
        w, mu, c = _steps(np.asarray(weights)[sl], np.asarray(means)[sl], np.asarray(covs)[sl])
        thr, area[sl] = _thresholds(w, mu, c, levels, samples, rng, with_draws=ranks)
        lp = mixture_logpdf(np.asarray(fut, np.float64)[sl], w, mu, c)  # (n, P)
        if ranks:
            thr, draws = thr
            rank[sl] = np.mean(draws >= lp[..., None], axis=-1)
            grid[sl] = _area_grid(draws, AREA_GRID)
        inside[sl] = lp[..., None] >= thr
    out = {"inside": inside, "area": area, "levels": levels}
    if ranks:
        out.update(rank=rank, area_grid=grid)
    return out


def summed(per_agent: dict, mask, select=None) -> dict:
    """coverage()'s sums of coverage_per_agent over the valid steps of the selected agents (select (N,) bool)."""
    m = np.asarray(mask, bool)
    if select is not None:
        m = m & np.asarray(select, bool)[:, None]
    return {"covered": np.sum(m[..., None] & per_agent["inside"], axis=0).T, "count": m.sum(axis=0),
            "area": np.sum(np.where(m[..., None], per_agent["area"], 0.0), axis=0).T, "levels": per_agent["levels"]}


# ---------------------------------------------------------------- the constant-velocity Gaussian baseline


def heading(obs_xy, obs_mask) -> np.ndarray:
    """(N, 2) unit vector of each agent's last valid displacement ((1, 0) where it has none or it is zero)."""
    from eval.baselines import constant_velocity

    v = constant_velocity(obs_xy, obs_mask, 1)[:, 0].astype(np.float64) - np.asarray(obs_xy, np.float64)[:, -1]
    r = np.linalg.norm(v, axis=-1, keepdims=True)
    return np.where(r > 1e-9, v / np.maximum(r, 1e-12), np.array([1.0, 0.0]))


def _rotation(h) -> np.ndarray:
    """(N, 2, 2): columns the heading and its left normal (local -> world)."""
    return np.stack([h, np.stack([-h[:, 1], h[:, 0]], axis=-1)], axis=-1)


def fit_cv_gaussian(obs_xy, obs_mask, fut_xy, fut_mask, min_var: float = 1e-6) -> np.ndarray:
    """(P, 2, 2): per horizon step the covariance of the last-step constant velocity's error in each agent's
    heading frame (along, across its last displacement), over the valid steps of the given (training) windows;
    its spread grows with the horizon as the errors do. Mean zero (the baseline's error is taken as unbiased)."""
    from eval.baselines import constant_velocity

    t_pred = fut_xy.shape[1]
    err = np.asarray(fut_xy, np.float64) - constant_velocity(obs_xy, obs_mask, t_pred)
    local = np.einsum("nji,npj->npi", _rotation(heading(obs_xy, obs_mask)), err)  # world -> local
    m = np.asarray(fut_mask, bool)[..., None, None]
    outer = local[..., :, None] * local[..., None, :]
    cov = np.sum(np.where(m, outer, 0.0), axis=0) / np.maximum(m.sum(axis=0), 1)
    return cov + min_var * np.eye(2)


def cv_gaussian(obs_xy, obs_mask, cov_local) -> tuple:
    """(weights (N, 1), means (N, 1, P, 2), covs (N, 1, P, 2, 2)): the last-step constant velocity with the fitted
    per-step covariance (fit_cv_gaussian) turned into each agent's heading."""
    from eval.baselines import constant_velocity

    t_pred = cov_local.shape[0]
    mean = constant_velocity(obs_xy, obs_mask, t_pred).astype(np.float64)
    r = _rotation(heading(obs_xy, obs_mask))
    covs = np.einsum("nij,pjk,nlk->npil", r, cov_local, r)
    return np.ones((mean.shape[0], 1)), mean[:, None], covs[:, None]
