"""Online recalibration of a mixture model's prediction regions on the robot: eval/recalibration.py's "online"
estimate, from the robot's own tracks, numpy only.

    cal = recalibrate.OnlineRecalibrator(t_pred=12, rate_hz=2.5)
    # every tracker message, beside online.Predictor:
    predictor.update(stamp, tracks); cal.observe(stamp, tracks)
    preds = predictor.predict(); cal.record(preds)
    cal.levels()        # (t_pred, L): per step, the level whose region holds each nominal fraction of true positions
    cal.radius2(0.9)    # (t_pred,): squared Mahalanobis radius of the recalibrated 90 % ellipse of one Gaussian

What it does
    record() keeps each track's model predictions with a mixture (TrackPrediction.mode_weights not None), one per
    record_every grid steps of 1 / rate_hz (a prediction whose first future stamp is less than that after the last
    kept one of its track is skipped: at a 15 Hz tracker successive predictions are nearly the same). observe() takes
    the tracker's rows (id, x, y[, ...]) as online.Predictor.update does; when a track's samples bracket a kept
    prediction's step time (the two samples at most max_gap_s apart), the position there (linear between them)
    is that step's outcome (ranked within the next few updates when many come at once: observe), and its rank --
    the predicted probability of the smallest region {x: p(x) >= p(outcome)} of the step's mixture, from `draws`
    seeded draws (exact, 1 - exp(-m^2 / 2), for one mode) -- joins the step's history (the latest `history`
    ranks). A step whose time passed while its track was not
    seen, or seen only across a longer gap, gets no outcome.
    levels() are per step the weighted quantiles (weighted_quantiles) of the prior's points (prior_windows windows'
    worth; none: nothing) and the history: the level at which the model's own regions held each nominal fraction of
    this robot's latest outcomes (nominal while nothing is known). With gamma > 0 (adaptive conformal inference,
    Gibbs and Candes 2021) the quantile asked is not the nominal level a itself but a_q, which each computation of
    the levels (at most once per grid step) moves by gamma * (a - the share covered of the outcomes ranked since the
    last one), covered: a rank <= the level its prediction was kept with (clipped to [0, 1]); so the share covered
    follows a where the ranks drift faster than the history forgets, at a speed that does not grow with the crowd.
    The trajectories, weights and covariances the planner gets are unchanged; what changes is which of the model's regions is
    drawn or handed on at a nominal level. radius2(level) is the squared Mahalanobis radius of that level's
    ellipse of one Gaussian -- exact for one mode, for the most likely mode of a mixture an approximation
    (its ellipse at the mixture's recalibrated level).
    Tracks unseen for stale_after_s are forgotten, and at most max_tracks tracks are kept (the oldest dropped).

Parity with the evaluation: fed the windows of eval.calibration in the order of their clock (predictions
recorded at their clock, outcomes observed at the step times) with record_every=1 (every window kept), levels()
equals eval.recalibration.levels_online with the same prior and prior_windows (tests/test_recalibration.py).
"""
from __future__ import division

import collections
import math

import numpy as np

# the online estimate's three settings, chosen on val streams by `python -m eval.recal_select` (README "Recalibrated
# regions": each val recording of a fold played as a new scene, its prior from the fold's other val recordings)
PRIOR_WINDOWS = 10.0  # the prior's weight in windows per step
HISTORY = 500  # the latest ranks kept per step
GAMMA = 0.03  # the ACI step per grid step: the quantile asked moves by GAMMA * (nominal - share covered)
DRAWS = 128  # draws per outcome for a mixture's rank (the rank's resolution 1 / DRAWS)
RECORD_EVERY = 3  # a track's prediction is kept every this many grid steps (1.2 s at 2.5 Hz): a 20-person scene
# still gives each step ~17 outcomes a second, at a third of the ranking's cost
PER_CALL = 16  # outcomes ranked per observe() at most, while the backlog is short (observe)
LEVELS = (0.5, 0.9, 0.95)
SNAP_S = 1e-6  # [s] a step time this close after a sample counts as reached (online.SNAP_S: float rounding of stamps)


def weighted_quantiles(values, weights, levels):
    """The smallest value whose cumulative weight reaches each level's share of the total weight (a step function;
    the value itself where a level is met exactly). values (n,), weights (n,), levels (L,); n >= 1."""
    values, weights = np.asarray(values, np.float64), np.asarray(weights, np.float64)
    order = np.argsort(values, kind="stable")
    v, cum = values[order], np.cumsum(weights[order])
    idx = np.searchsorted(cum, np.asarray(levels, np.float64) * cum[-1] - 1e-12 * cum[-1], side="left")
    return v[np.minimum(idx, len(v) - 1)]


def nested(levels, nominal):
    """levels (..., L) raised where needed so that a higher nominal level never gets a smaller one than a lower
    nominal level (the regions stay nested: the pooled quantiles are, but ACI moves each level's quantile on its
    own and the 90 % one can pass the 95 % one)."""
    order = np.argsort(np.asarray(nominal), kind="stable")
    out = np.array(levels, np.float64, copy=True)
    out[..., order] = np.maximum.accumulate(out[..., order], axis=-1)
    return out


def gaussian_rank(x, mean, cov):
    """(n,) the probability of the smallest ellipse of N(mean, cov) holding x: 1 - exp(-m^2 / 2), m the
    Mahalanobis distance (the chi-square cdf of 2 degrees of freedom). x, mean (n, 2), cov (n, 2, 2)."""
    d = np.asarray(x, np.float64) - np.asarray(mean, np.float64)
    c = np.asarray(cov, np.float64)
    a, b, e = c[:, 0, 0], c[:, 0, 1], c[:, 1, 1]
    m2 = (e * d[:, 0] ** 2 - 2.0 * b * d[:, 0] * d[:, 1] + a * d[:, 1] ** 2) / (a * e - b * b)
    return -np.expm1(-0.5 * m2)


def mixture_terms(weights, means, covs):
    """What the mixture's density needs, computed once per component: (means (..., K, 2), the inverse covariance's
    entries ia, ib, ie (..., K), log w_k - log(2 pi sqrt(det cov_k)) (..., K)). One definition with the evaluation
    (eval/uncertainty.py imports it)."""
    c = np.asarray(covs, np.float64)
    a, b, e = c[..., 0, 0], c[..., 0, 1], c[..., 1, 1]
    det = a * e - b * b
    with np.errstate(divide="ignore"):  # a zero weight is log 0 = -inf, which logsumexp handles
        const = np.log(np.asarray(weights, np.float64)) - 0.5 * np.log(det) - np.log(2.0 * np.pi)
    return np.asarray(means, np.float64), e / det, -b / det, a / det, const


def mixture_logpdf(x, weights, means, covs, terms=None):
    """log sum_k w_k N(x; mean_k, cov_k): x (..., 2), weights (..., K), means (..., K, 2), covs (..., K, 2, 2);
    terms: mixture_terms of them, broadcastable against x's leading axes (then weights, means, covs are unused).
    The quadratic form is written out: an einsum over 2x2 blocks is ~10x slower at these sizes."""
    mu, ia, ib, ie, const = mixture_terms(weights, means, covs) if terms is None else terms
    x = np.asarray(x, np.float64)
    dx = x[..., None, 0] - mu[..., 0]  # (..., K)
    dy = x[..., None, 1] - mu[..., 1]
    q = ia * dx * dx
    q += 2.0 * ib * dx * dy
    q += ie * dy * dy
    z = const - 0.5 * q
    top = np.max(z, axis=-1, keepdims=True)
    z -= top
    return top[..., 0] + np.log(np.sum(np.exp(z), axis=-1))


def mixture_rank(x, weights, means, covs, rng, draws=DRAWS):
    """(n,) the fraction of `draws` draws of each mixture whose density is at least that of x: the probability of
    the smallest highest-density region holding x (eval/uncertainty.py's rank). x (n, 2), weights (n, K),
    means (n, K, 2), covs (n, K, 2, 2); K = 1 is exact (gaussian_rank)."""
    weights = np.asarray(weights, np.float64)
    if weights.shape[1] == 1:
        return gaussian_rank(x, np.asarray(means)[:, 0], np.asarray(covs)[:, 0])
    means, covs = np.asarray(means, np.float64), np.asarray(covs, np.float64)
    n, k = weights.shape
    comp = np.minimum((rng.random((n, draws, 1)) > np.cumsum(weights, axis=-1)[:, None]).sum(-1), k - 1)
    a, b, e = covs[..., 0, 0], covs[..., 0, 1], covs[..., 1, 1]
    l00 = np.sqrt(a)  # the Cholesky factor [[l00, 0], [l10, l11]] of each covariance, written out
    l10 = b / l00
    l11 = np.sqrt(np.maximum(e - l10 * l10, 0.0))
    rows = np.arange(n)[:, None]
    z = rng.standard_normal((n, draws, 2))
    pts = means[rows, comp] + np.stack([l00[rows, comp] * z[..., 0],
                                        l10[rows, comp] * z[..., 0] + l11[rows, comp] * z[..., 1]], axis=-1)
    terms = tuple(t[:, None] for t in mixture_terms(weights, means, covs))  # broadcast over the draws
    lp = mixture_logpdf(pts, None, None, None, terms)  # (n, draws)
    lx = mixture_logpdf(np.asarray(x, np.float64)[:, None], None, None, None, terms)  # (n, 1)
    return np.mean(lp >= lx, axis=-1)


class OnlineRecalibrator(object):
    """Module docstring."""

    def __init__(self, t_pred, rate_hz, levels=LEVELS, prior=None, prior_windows=PRIOR_WINDOWS, draws=DRAWS,
                 history=HISTORY, max_gap_s=1.0, stale_after_s=3.0, max_tracks=200, seed=0, per_call=PER_CALL,
                 record_every=RECORD_EVERY, gamma=GAMMA):
        self.t_pred, self.rate_hz = int(t_pred), float(rate_hz)
        self.nominal = np.asarray(levels, np.float64)
        if self.t_pred < 1 or not self.rate_hz > 0 or not np.all((self.nominal > 0) & (self.nominal < 1)):
            raise ValueError("OnlineRecalibrator: t_pred >= 1, rate_hz > 0 and levels in (0, 1) needed")
        self.prior = None if prior is None else np.asarray(prior, np.float64)
        if self.prior is not None and (self.prior.ndim != 2 or self.prior.shape[1] != self.t_pred):
            raise ValueError("OnlineRecalibrator: prior must be (points, t_pred), got %s" % (self.prior.shape,))
        self.prior_windows, self.draws, self.gamma = float(prior_windows), int(draws), float(gamma)
        if not (self.gamma >= 0 and math.isfinite(self.gamma)):
            raise ValueError("OnlineRecalibrator: gamma must be a finite number >= 0, got %r" % (gamma,))
        self._asked = np.tile(self.nominal, (self.t_pred, 1))  # per step the quantile asked at each level (ACI)
        self._covered = np.zeros_like(self._asked)  # per step and level: outcomes covered since the levels were computed
        self._since = np.zeros(self.t_pred)  # per step: outcomes ranked since then
        self.max_gap_s, self.stale_after_s, self.max_tracks = float(max_gap_s), float(stale_after_s), int(max_tracks)
        self._rng = np.random.default_rng(seed)
        self.per_call = max(1, int(per_call))
        self._backlog = collections.deque()  # outcomes found, their ranks not computed yet (observe)
        self.record_every = max(1, int(record_every))
        self._ranks = np.zeros((self.t_pred, max(1, int(history))))  # per step a ring of the latest ranks
        self._count = np.zeros(self.t_pred, np.int64)  # ranks ever added per step
        self._recorded = {}  # track id -> first future stamp of its last kept prediction
        self._pending = {}  # track id -> list of [t (P,), weights (K,), means (K, P, 2), covs (K, P, 2, 2), next step,
        # the levels (P, L) it was kept with]
        self._last = collections.OrderedDict()  # track id -> (stamp, x, y) of its latest sample, oldest first
        self._latest = None
        self._levels, self._levels_at, self._fresh = None, None, False  # levels() cached, the stamp, new ranks since

    def reset(self):
        """Forget the kept predictions and samples (the stream jumped back); the outcomes learnt so far stay."""
        self._pending.clear()
        self._last.clear()
        self._backlog.clear()
        self._recorded.clear()
        self._latest = None

    def outcomes(self):
        """(t_pred,) the number of outcomes in each step's history."""
        return np.minimum(self._count, self._ranks.shape[1])

    def record(self, predictions):
        """Keep the model predictions with a mixture of {track_id: TrackPrediction} (one per track and grid step)."""
        kept = None  # the levels the kept predictions are given (ACI): the same for all of this call, computed once
        for tid, p in predictions.items():
            if getattr(p, "mode_weights", None) is None:
                continue  # constant-velocity fallback or a single-trajectory model: no region to recalibrate
            t = np.asarray(p.t, np.float64)
            last = self._recorded.get(tid)
            if last is not None and t[0] < last + (self.record_every - 1e-6) / self.rate_hz:
                continue
            self._recorded[tid] = t[0]
            if kept is None and self.gamma > 0:
                kept = self.levels()
            self._pending.setdefault(tid, []).append([t, np.asarray(p.mode_weights, np.float64), np.asarray(p.modes, np.float64),
                         np.asarray(p.mode_covs, np.float64), 0, kept])

    def observe(self, stamp, tracks):
        """Resolve the kept predictions' steps that this update's samples bracket (module docstring); tracks rows
        (id, x, y[, ...]) as online.Predictor.update. Returns the number of outcomes ranked (those found now and
        earlier ones waiting: at most max(per_call, a quarter of those waiting) per call)."""
        stamp = float(stamp)
        items = []  # (step, x, weights, means, covs, the step's levels when kept) of the outcomes found
        for row in tracks:
            tid, x, y = row[0], float(row[1]), float(row[2])
            if not (math.isfinite(x) and math.isfinite(y)):
                continue
            prev = self._last.pop(tid, None)
            self._last[tid] = (stamp, x, y)
            for pred in self._pending.get(tid, ()):
                t, w, mu, cv, j, kept = pred
                while j < self.t_pred and t[j] <= stamp + SNAP_S:
                    lv = None if kept is None else kept[j]
                    if prev is not None and prev[0] < t[j] - SNAP_S and stamp - prev[0] <= self.max_gap_s:
                        f = min((t[j] - prev[0]) / (stamp - prev[0]), 1.0)
                        items.append((j, (prev[1] + f * (x - prev[1]), prev[2] + f * (y - prev[2])), w, mu[:, j],
                                      cv[:, j], lv))
                    elif prev is not None and abs(prev[0] - t[j]) <= SNAP_S:
                        items.append((j, prev[1:], w, mu[:, j], cv[:, j], lv))
                    j += 1
                pred[4] = j
            if tid in self._pending:
                left = [p for p in self._pending[tid] if p[4] < self.t_pred]
                if left:
                    self._pending[tid] = left
                else:
                    del self._pending[tid]
        self._latest = stamp if self._latest is None else max(self._latest, stamp)
        self._forget()
        self._backlog.extend(items)
        # a burst (every track's kept predictions reach their step times in the same update, once per grid step
        # at a fast tracker) is spread over the next updates: at most per_call outcomes, or a quarter of the
        # backlog when more are waiting (a backlog then stays below 4 updates' worth)
        n = min(len(self._backlog), max(self.per_call, -(-len(self._backlog) // 4)))
        if not n:
            return 0
        items = [self._backlog.popleft() for _ in range(n)]
        by_k = collections.defaultdict(list)  # one batch per number of modes
        for it in items:
            by_k[len(it[2])].append(it)
        for group in by_k.values():
            ranks = mixture_rank(np.array([it[1] for it in group]), np.array([it[2] for it in group]),
                                 np.array([it[3] for it in group]), np.array([it[4] for it in group]), self._rng,
                                 self.draws)
            for it, r in zip(group, ranks):
                j = it[0]
                self._ranks[j, self._count[j] % self._ranks.shape[1]] = r
                self._count[j] += 1
                if it[5] is not None:  # ACI: counted here, applied when the levels are next computed
                    self._covered[j] += r <= it[5]
                    self._since[j] += 1
        self._fresh = True
        return len(items)

    def _forget(self):
        while self._last:
            tid, (s, _, _) = next(iter(self._last.items()))
            if self._latest - s <= self.stale_after_s and len(self._last) <= self.max_tracks:
                break
            del self._last[tid]
            self._pending.pop(tid, None)
        for tid in [t for t in self._pending if t not in self._last]:
            del self._pending[tid]
        for tid in [t for t in self._recorded if t not in self._last]:
            del self._recorded[tid]

    def levels(self):
        """(t_pred, L) the recalibrated level of each nominal level at each step (module docstring); computed again
        only after new outcomes, at most once per grid step 1 / rate_hz of stamps."""
        due = self._levels_at is None or self._latest is None or (
            self._latest >= self._levels_at + 1.0 / self.rate_hz - SNAP_S)
        if self._levels is not None and not (self._fresh and due):
            return self._levels.copy()
        out = np.empty((self.t_pred, len(self.nominal)))
        seen = self._since > 0
        if self.gamma > 0 and seen.any():  # one ACI step for the outcomes ranked since the levels were last computed
            share = self._covered[seen] / self._since[seen][:, None]
            self._asked[seen] = np.clip(self._asked[seen] + self.gamma * (self.nominal - share), 0.0, 1.0)
            self._covered[:], self._since[:] = 0.0, 0.0
        for j in range(self.t_pred):
            pv = np.zeros(0) if self.prior is None else self.prior[:, j][np.isfinite(self.prior[:, j])]
            hv = self._ranks[j, :min(self._count[j], self._ranks.shape[1])]
            if not len(pv) and not len(hv):
                out[j] = self._asked[j]
                continue
            w = np.concatenate([np.full(len(pv), self.prior_windows / max(len(pv), 1)), np.ones(len(hv))])
            out[j] = weighted_quantiles(np.concatenate([pv, hv]), w, self._asked[j])
        out = nested(out, self.nominal)
        self._levels, self._levels_at, self._fresh = out, self._latest, False
        return out.copy()

    def radius2(self, level):
        """(t_pred,) the squared Mahalanobis radius -2 ln(1 - a) of each step's recalibrated level a of `level`
        (one of the nominal levels)."""
        i = int(np.argmin(np.abs(self.nominal - float(level))))
        if abs(self.nominal[i] - float(level)) > 1e-9:
            raise ValueError("radius2: %r is not one of the levels %s" % (level, self.nominal.tolist()))
        a = np.minimum(self.levels()[:, i], 1.0 - 1e-9)
        return -2.0 * np.log1p(-a)
