"""Online predictor for the robot: feed the tracker's tracks as they come, ask for predictions at any tick.

Imports numpy and the standard library only; Python 3.8 syntax, numpy >= 1.17 APIs. Copy
`export/robot/online.py` next to `export/robot/runtime.py` and `export/robot/features.py` on the robot.

    import online
    pred = online.Predictor.load("context.npz")
    pred.update(msg.header.stamp.to_sec(), [(p.track_id, p.pose.x, p.pose.y) for p in msg.tracks])
    for track_id, p in pred.predict().items():
        p.t, p.xy, p.source, p.context  # (T_pred,) stamps, (T_pred, 2) [m], "model" | "constant_velocity", str | None
        p.covs, p.modes, p.mode_weights, p.mode_covs  # a mixture model's (below); None otherwise

Rules (rate, t_obs, t_pred, min_obs and the clustering parameters come from the model file's header)
----------------------------------------------------------------------------------------------------
update(stamp, tracks)
    stamp is the tracker's header stamp [s] (float); tracks is an iterable of (id, x, y) or
    (id, x, y, heading): every track the tracker holds at that stamp, at whatever rate and however
    irregularly it publishes. ids are any hashable values (compared with ==). heading is accepted and
    ignored (the model derives headings from displacements). A row of another length is a ValueError
    and leaves the predictor unchanged. Rows with a non-finite x or y, or one beyond MAX_ABS_POSITION_M
    (1e7 m: no map frame is that large; such values are a unit or decoding fault), are skipped and
    counted in `fallbacks["implausible position"]`; if an id appears twice in one update, its last row
    wins.
    A row whose id is not equal to itself (a float or numpy NaN: it would start a new track at every
    update) is skipped and counted in `fallbacks["invalid id"]`. An unhashable id, an x or y
    that is not a number, or a stamp that is not a number is a ValueError and leaves the predictor
    unchanged.
    A stamp older than the latest one is ignored (counted in `n_ignored`); so is a non-finite stamp.
    A clock that jumps back (a bag replayed again, a simulator restart) therefore needs reset().
    A stamp equal to the latest one replaces that stamp's data: the samples of the earlier update at
    that stamp are removed (a track then left without samples is dropped) and the new ones taken.
Stamps are seconds
    The grid is in seconds at the model rate (0.4 s at 2.5 Hz); milli- or nanosecond stamps would
    silently give nothing but standing people. So update() refuses stamps that cannot be seconds with
    a one-line ValueError naming the likely unit and the fix ("stamps look like nanoseconds
    (successive updates 66,666,667 apart: 15 Hz in nanoseconds, slower than any tracker in seconds);
    pass seconds: stamp * 1e-9"),
    rather than rescaling them (a guess that the caller's own stamps would then disagree with):
    - a stamp with |stamp| > MAX_STAMP_S (1e11 s, the year 5138): every clock since 1970 in ms, us
      or ns; refused from the first update;
    - the last UNIT_GAPS (3) gaps between successive stamps all >= UNIT_GAP (5): a tracker publishes
      at 1-100 Hz, 0.01-1 s apart in seconds, 10-1000 in ms, 1e7-1e9 in ns (no overlap); this catches
      small stamps in ms, us or ns (a simulator clock from 0, a monotonic clock) at the 4th update
      (the first three are taken: every track then holds its latest sample only, a standing person,
      as at the start of any stream). The unit named is the one that makes the rate nearest 10 Hz.
    A stream in seconds at 1-100 Hz is never refused: unix stamps (~1.7e9 s) are far below 1e11, and
    its gaps are < 5 s; a pause (one long gap, or two) is no refusal either, and any gap < 5 s ends a
    run of long ones. (A seconds stream that stalls for three gaps >= 5 s in a row is refused while it
    does: slower than any tracker; with the default stale_after_s every track is stale at each such
    update anyway.) Refused stamps count in the gaps (so a ms stream stays refused), and on a refusal
    the tracks held are dropped (they came in the wrong unit), so predict() returns {}; after fixing
    the caller, reset().
    export/robot/ros_messages.py converts the message stamps (sec, nanosec) to seconds itself.
Bounded state (nothing grows without bound however long it runs)
    History: after each update, only samples newer than latest - ((t_obs + 1) / rate + history_margin_s)
    are kept (strictly newer), and at most MAX_SAMPLES_PER_TRACK per track (the oldest go first; only
    matters above ~400 Hz). A track left without samples is dropped.
    Stale: a track whose last sample is more than stale_after_s older than the latest stamp is dropped.
    Count: at most max_tracks tracks are held; beyond that the least recently seen (oldest last sample)
    are dropped, ties (one update with more than max_tracks tracks) broken by keeping the later rows.
    Tracks absent from an update are kept until stale, so an occluded track that re-appears continues
    its history.
predict() -> {track_id: TrackPrediction}
    At the latest stamp, for every track of the latest update (that is still held), in update order;
    {} before the first update and after an empty update.
Resampling to the model rate
    The model grid is the T_obs + 1 times g_k = latest - (t_obs - k) / rate, k = 0..t_obs (the extra
    first frame gives the displacement of the first observed step, as in the offline preparation).
    Every held track (also those absent from the latest update: the clustering is over everyone
    present in a frame) is resampled at the grid times. Segments: a track's samples are split where
    two consecutive ones are more than max_gap_s apart; nothing is ever estimated across such a gap.
    Mask (which grid frames a track has; the same for both rules below): a frame is present if a
    sample lies within SNAP_S (1e-6 s, float rounding of the stamps; 1 ulp of a 1.7e9 s ROS stamp is
    2.4e-7 s) of g_k, or the samples just before and just after g_k are at most max_gap_s apart. A
    grid frame before the track's first (kept) sample, after its last sample, or inside a gap longer
    than max_gap_s is masked (absent) -- no extrapolation; so a track that re-appears after a gap >
    max_gap_s starts a fresh history segment. (This is the offline resampling rule of
    data_prep/resample.py: interpolate within a track, never across a gap longer than max_gap_s.)
    Position, resample="fit" (the default): every sample is used. The window of g_k is the samples
    of g_k's segment with |t - g_k| <= 1 / (2 rate) (+ SNAP_S), one grid step wide, so the windows
    tile the time axis; where g_k is its segment's last sample (within SNAP_S; always so at the latest
    frame of a track of the latest update) the window is one-sided, (g_k - 1 / rate, g_k] (a whole
    step back, open at the far end: samples within 2 SNAP_S of it are left out), and likewise
    [g_k, g_k + 1 / rate) at a segment's first sample. If the window holds >= 2 samples and g_k lies
    within their time span (within SNAP_S), the position is the least-squares line x(t), y(t)
    through the window's samples (equal weights) evaluated at g_k. Why a line: it is unbiased for
    straight-line motion wherever g_k sits in the window, also one-sided at the latest frame, where
    a plain mean of the samples would lag by half the window (0.2 s, ~0.25 m at walking speed at
    2.5 Hz); on gentle curves its bias is ~a w^2 / 12 (a the acceleration, w the window length:
    < 5 mm at 0.34 m/s^2 over 0.4 s). Its noise is sigma / sqrt(n) at the centre of a window of n
    evenly spread samples (n = 7 at 15 Hz in a 2.5 Hz grid: 0.38 sigma) and ~2 sigma / sqrt(n) at
    the one-sided end (6 samples at 15 Hz: 0.72 sigma), never above sigma (the fit evaluated
    within its samples' span), where the two-sample rule gives sigma at a sample (and ~0.8 sigma on
    average between two). Otherwise (0 or 1 sample in the window, or all of them on one side of g_k)
    the position is that of resample="interpolate". With updates at the grid times each window holds
    the one sample at g_k (the neighbours are a whole step away, outside it), so the grid values are
    exactly the samples, as offline; straight-line motion is reproduced at any rate (to rounding).
    Position, resample="interpolate" (the rule before "fit"; kept for comparison): a sample within
    SNAP_S of g_k is taken as is; otherwise the position is linearly interpolated between the samples
    just before and just after g_k -- two samples per grid frame, whatever the tracker's rate.
    History needed: interpolation needs the sample before g_0, the fit window of g_0 reaches half a
    step (a whole step at a segment's end) before it; both are kept when they are less than
    1 / rate + history_margin_s older than g_0 (Bounded state; the window is covered with any
    history_margin_s >= 0), so with max_gap_s > 1 / rate + history_margin_s a long gap just
    before g_0 can mask g_0 rather than be interpolated.
    The grid goes through runtime.Model.windows_from_tracks (the offline path: context features of
    export.robot.features.grid_features with the model's clustering parameters, then the last t_obs frames
    form the windows) and runtime.Model.predict (predict_mixture for a mixture model).
Model or constant velocity
    A track of the latest update with at least min_obs observed frames among the last t_obs grid
    frames is predicted by the model (source "model"; context = the argmax class of the context head,
    None for a context-free model). A track of the latest update with fewer is extrapolated at constant
    velocity from its latest samples (source "constant_velocity", context None): v = the least-squares
    slope of position on time over the samples of its current segment (no gap > max_gap_s) within the
    last CV_FIT_STEPS / rate seconds (0.8 s at 2.5 Hz), from the latest sample; with two samples that is
    (p_n - p_{n-1}) / (t_n - t_{n-1}), zero with one. (At 15 Hz and 0.05 m jitter per axis the
    two-sample velocity is off by 1.3 m/s on average; the slope by 0.22 m/s over 6 samples (0.33 s),
    0.08 m/s over 12; tests/test_online_stream.py.)
    Both give positions at t = latest + j / rate, j = 1..t_pred.
Mixture models (model option modes = K > 0: export/robot/mixture.py)
    The windows go through runtime.Model.predict_mixture instead of predict, and a track predicted by
    the model also gets covs (T_pred, 2, 2) [m^2], modes (K, T_pred, 2) [m], mode_weights (K,) (summing
    to 1) and mode_covs (K, T_pred, 2, 2) [m^2], the modes in the model's order; xy is the mean of the
    most likely mode (argmax of mode_weights: what CoHAN gets, and what predict gives) and covs its
    covariance, the Gaussian of each predicted step's position in the map frame. The local origin
    (below) is added to xy and to every mode's mean, not to the covariances (a shift does not change
    them). Constant-velocity fallbacks and single-trajectory models have None in all four fields.
Nothing non-finite is returned
    A model prediction with a non-finite value (a corrupted file that passed the load checks, an
    overflow; for a mixture model, in any mode's weight, mean or covariance) is replaced by the
    constant-velocity fallback of that track, counted in
    `fallbacks["non-finite model output"]`; a track whose fallback is not finite either is left out,
    counted in `fallbacks["non-finite output dropped"]`. So every returned pose is finite.
Parity with the offline pipeline
    With updates exactly at the grid times k / rate, predict() equals runtime.Model.predict_tracks on
    the same rows (the grid values are the samples themselves), provided stale_after_s > (t_obs - 1) / rate
    (else a track that vanished more than stale_after_s ago is dropped here but still counts in the
    clustering features of the earlier window frames offline; the default 3.0 s meets this up to
    t_obs = 8 at 2.5 Hz, the default model's 2.8 s) and max_gap_s < 2 / rate where the rows have
    holes (offline, a missing grid row is absent; here a hole of one frame would be interpolated, as
    data_prep's resampling does). This holds for both resample rules (one sample per window), for
    positions within 1 km of (0, 0); beyond, each works relative to its own origin (predict() the one
    below, predict_tracks runtime.tracks_origin per call), so the two agree to float32 rounding only.
Map frames far from (0, 0) (UTM, say)
    Positions stay float64 here; the network runs in float32, where a UTM northing (5e6 m) is 0.5 m
    coarse. So predict() subtracts an origin from the grid (in float64) before the windows go to the
    runtime and adds it back to the model's predictions (and to a mixture's mode means; the
    covariances are the same in both frames): (0, 0) while every position held lies within
    LOCAL_EXTENT_M (1 km) of it -- streams near (0, 0) are computed exactly as without it -- and
    otherwise the centre of the held positions' bounding box rounded to whole metres, kept until a
    position lies more than 1 km from it (so that the frame cache of the runtime keeps working). The
    predictions of a stream shifted by a UTM offset are those of the unshifted stream plus the offset
    (to ~1e-5 m, float32 rounding; 2.5 m apart without the origin, with the adaptive Kalman base:
    tests/test_utm.py); the offline prepared data use the same rule per scene (data_prep/prepare.py).
    The constant-velocity fallback works relative to the latest sample anyway.
Threads
    update() and predict() may be called from different threads (a rospy subscriber and a timer): the
    state is guarded by a lock; predict() takes a snapshot under it and runs the model outside it.
Also: reset() forgets everything; grid() returns the resampled grid (times, ids, xy, mask) predict()
uses; n_samples (samples held), n_ignored (updates ignored), fallbacks (counts per reason, above: "implausible
position", "invalid id", "non-finite model output", "non-finite output dropped"), latest_stamp. Predictor(...,
resample="fit" | "interpolate") picks the resampling rule (above); a ValueError for another value.
"""
from __future__ import print_function

import collections
import math
import threading

import numpy as np

try:  # works as `export.robot.online` in the project and as a lone `online.py` next to `runtime.py` on the robot
    from export.robot import runtime
except ImportError:  # pragma: no cover - exercised on the robot only
    import runtime  # type: ignore

MAX_SAMPLES_PER_TRACK = 2048  # hard cap per track, whatever the tracker's rate
SNAP_S = 1e-6  # a sample this close to a grid time [s] is taken as is (float rounding of stamps ~1.7e9 s: 2.4e-7 s)
CV_FIT_STEPS = 2.0  # the constant-velocity fallback fits its velocity over the last this many grid steps
MAX_ABS_POSITION_M = 1e7  # rows with |x| or |y| above this are skipped (UTM northings reach 1e7 m)
LOCAL_EXTENT_M = 1000.0  # [m] positions within this of the origin keep it (data_prep/prepare.py's rule)
FALLBACK_REASONS = ("implausible position", "invalid id", "non-finite model output", "non-finite output dropped")
# stamps in another unit than seconds (module docstring, "Stamps are seconds"):
MAX_STAMP_S = 1e11  # [s] no clock in seconds reads this (the year 5138); milli-, micro- and nanoseconds since 1970 do
UNIT_GAP = 5.0  # successive stamps this far apart or more are slower than any tracker when read as seconds
UNIT_GAPS = 3  # this many such gaps in a row (and no shorter one between): the stamps are not seconds
STAMP_UNITS = (("milliseconds", 1e-3, "1e-3"), ("microseconds", 1e-6, "1e-6"), ("nanoseconds", 1e-9, "1e-9"))
RESAMPLE_RULES = ("fit", "interpolate")  # Predictor(resample=...): local line fit (default) or the two-sample rule

TrackPrediction = collections.namedtuple("TrackPrediction", ["track_id", "t", "xy", "source", "context", "covs",
                                                               "modes", "mode_weights", "mode_covs"],
                                         defaults=(None, None, None, None))
TrackPrediction.__doc__ = """One track's prediction: t (T_pred,) absolute stamps [s], xy (T_pred, 2) [m],
source "model" or "constant_velocity", context (scene context class; None for a context-free model or CV).
A mixture model's (model option modes = K > 0) predictions by the model also carry covs (T_pred, 2, 2) [m^2]
(the covariance of xy, the most likely mode's), modes (K, T_pred, 2) [m] (every mode's mean, in the model's
mode order), mode_weights (K,) (their probabilities, summing to 1; xy = modes[argmax(mode_weights)]) and
mode_covs (K, T_pred, 2, 2) [m^2]; all four are None for a single-trajectory model and for constant velocity.
The five-field construction TrackPrediction(track_id, t, xy, source, context) still works."""


def _since(samples, t0):
    """The samples (stamp, x, y) with stamp >= t0, oldest first: walked from the newest end, since a
    track holds its whole history (up to MAX_SAMPLES_PER_TRACK) and the fallback needs its last 0.8 s."""
    out = []
    for r in reversed(samples):
        if r[0] < t0:
            break
        out.append(r)
    out.reverse()
    return out


class _Track(object):
    __slots__ = ("samples", "seq")

    def __init__(self):
        self.samples = collections.deque(maxlen=MAX_SAMPLES_PER_TRACK)  # (stamp, x, y), stamps increasing
        self.seq = 0  # order of the last sample over all tracks (ties of last_seen)

    @property
    def last_seen(self):
        return self.samples[-1][0]


class Predictor(object):
    """Online people-motion predictor over a stream of tracker updates (rules: module docstring)."""

    @classmethod
    def load(cls, path, max_gap_s=1.0, stale_after_s=3.0, max_tracks=200, history_margin_s=1.0, resample="fit"):
        return cls(runtime.Model.load(path), max_gap_s=max_gap_s, stale_after_s=stale_after_s,
                   max_tracks=max_tracks, history_margin_s=history_margin_s, resample=resample)

    def __init__(self, model, max_gap_s=1.0, stale_after_s=3.0, max_tracks=200, history_margin_s=1.0,
                 resample="fit"):
        if not max_gap_s > 0:
            raise ValueError("max_gap_s must be > 0, got {!r}".format(max_gap_s))
        if not stale_after_s >= 0:
            raise ValueError("stale_after_s must be >= 0, got {!r}".format(stale_after_s))
        if int(max_tracks) < 1:
            raise ValueError("max_tracks must be >= 1, got {!r}".format(max_tracks))
        if not history_margin_s >= 0:
            raise ValueError("history_margin_s must be >= 0, got {!r}".format(history_margin_s))
        if resample not in RESAMPLE_RULES:
            raise ValueError("resample must be one of {}, got {!r}".format(RESAMPLE_RULES, resample))
        self.model = model
        self.max_gap_s = float(max_gap_s)
        self.stale_after_s = float(stale_after_s)
        self.max_tracks = int(max_tracks)
        self.history_margin_s = float(history_margin_s)
        self.resample = resample
        self.rate_hz = model.rate_hz
        self.t_obs = model.t_obs
        self.t_pred = model.t_pred
        self.min_obs = int(model.header.get("min_obs", 2))
        self.history_s = (self.t_obs + 1) / self.rate_hz + self.history_margin_s
        self.snap_s = SNAP_S
        self._lock = threading.RLock()
        self.reset()

    def reset(self):
        """Forget every track and the latest stamp (e.g. after the clock jumped back)."""
        with self._lock:
            self._tracks = {}  # id -> _Track
            self._latest = None
            self._present = []  # ids of the latest update, in its order
            self._seq = 0
            self.n_ignored = 0
            self.fallbacks = dict.fromkeys(FALLBACK_REASONS, 0)  # counts since the last reset (module docstring)
            self._origin = (0.0, 0.0)  # subtracted from the grid before the network (module docstring)
            self._unit_prev = None  # the newest stamp seen, a refused one included (the unit rule)
            self._unit_gaps = collections.deque(maxlen=UNIT_GAPS)  # the gaps between the latest stamps seen

    @property
    def n_tracks(self):
        """Tracks currently held."""
        return len(self._tracks)

    @property
    def n_samples(self):
        """Samples currently held, over all tracks."""
        with self._lock:
            return sum(len(tr.samples) for tr in self._tracks.values())

    @property
    def latest_stamp(self):
        return self._latest

    # ------------------------------------------------------------------ update

    def update(self, stamp, tracks):
        """Take the tracker's tracks at `stamp` [s] (see the module docstring for the rules).

        A ValueError, the predictor unchanged, for a row that is not (id, x, y[, heading]) with a hashable
        id and numbers x, y, or a stamp that is not a number; a ValueError for stamps that are not
        seconds (milli-, micro-, nanoseconds: "Stamps are seconds" in the module docstring), the tracks
        held then dropped so that predict() returns {} until updates in seconds come (after reset())."""
        try:
            stamp = float(stamp)
        except (TypeError, ValueError, OverflowError):  # None, a str, a ROS time object, an int beyond float
            raise ValueError("stamp must be a number of seconds (a ROS time: stamp.to_sec()), got {}".format(
                repr(stamp)[:80])) from None
        rows = collections.OrderedDict()
        bad = invalid = 0
        try:
            tracks = iter(tracks)
        except TypeError:
            raise ValueError("tracks must be an iterable of (id, x, y[, heading]) rows, got {}".format(
                repr(tracks)[:80])) from None
        for row in tracks:
            try:
                row = tuple(row)
            except TypeError:
                row = (row,)  # not a sequence: refused below as a row of one value
            if len(row) not in (3, 4):
                raise ValueError("a track must be (id, x, y) or (id, x, y, heading), got {}".format(repr(row)[:200]))
            tid = row[0]
            try:
                hash(tid)
            except TypeError:
                raise ValueError("a track id must be hashable (an int or a str), got {}".format(repr(tid)[:80])) from None
            try:
                x, y = float(row[1]), float(row[2])
            except (TypeError, ValueError, OverflowError):
                raise ValueError("track {}: x and y must be numbers [m], got {}, {}".format(
                    repr(tid)[:80], repr(row[1])[:80], repr(row[2])[:80])) from None
            try:  # NaN (float or numpy): never equal to itself, it would start a new track every update
                invalid_id = not bool(tid == tid)
            except (TypeError, ValueError):  # an equality without a truth value (pandas.NA)
                invalid_id = True
            if invalid_id:
                invalid += 1
            elif math.isfinite(x) and math.isfinite(y) and abs(x) <= MAX_ABS_POSITION_M and abs(y) <= MAX_ABS_POSITION_M:
                rows.pop(tid, None)  # the last row of an id wins, at its position
                rows[tid] = (x, y)
            elif not (math.isnan(x) or math.isnan(y)):  # NaN: the tracker's "no position"; inf / huge: a fault
                bad += 1
        with self._lock:
            if math.isfinite(stamp):
                unit = self._stamp_unit(stamp)
                if unit is not None:
                    self._tracks, self._present = {}, []  # taken in that unit: nothing of it may be predicted
                    raise ValueError(unit)
            self.fallbacks["implausible position"] += bad
            self.fallbacks["invalid id"] += invalid
            if not math.isfinite(stamp) or (self._latest is not None and stamp < self._latest):
                self.n_ignored += 1
                return
            if self._latest is not None and stamp == self._latest:  # replace this stamp's data
                for tid in self._present:
                    tr = self._tracks.get(tid)
                    if tr is not None and tr.samples and tr.samples[-1][0] == stamp:
                        tr.samples.pop()
                        if not tr.samples:
                            del self._tracks[tid]
            for tid, (x, y) in rows.items():
                tr = self._tracks.get(tid)
                if tr is None:
                    tr = self._tracks[tid] = _Track()
                tr.samples.append((stamp, x, y))
                self._seq += 1
                tr.seq = self._seq
            self._latest = stamp
            self._prune()
            self._present = [tid for tid in rows if tid in self._tracks]

    def _stamp_unit(self, stamp):
        """None for stamps in seconds, else the message naming their likely unit (rule: module docstring,
        "Stamps are seconds"). Keeps the gaps between the newest stamps seen, refused ones included."""
        if self._unit_prev is not None and stamp > self._unit_prev:
            self._unit_gaps.append(stamp - self._unit_prev)
        if self._unit_prev is None or stamp > self._unit_prev:
            self._unit_prev = stamp
        gaps = sorted(self._unit_gaps)
        slow = len(gaps) == UNIT_GAPS and gaps[0] >= UNIT_GAP
        if abs(stamp) <= MAX_STAMP_S and not slow:
            return None
        if gaps and gaps[0] >= UNIT_GAP:  # the unit whose update rate is nearest 10 Hz (the middle of 1-100 Hz)
            gap = gaps[len(gaps) // 2]
            name, scale, factor = min(STAMP_UNITS, key=lambda u: abs(math.log10(gap * u[1]) + 1.0))
            shown = "{:,.0f}".format(gap) if gap >= 1000 else "{:.3g}".format(gap)
            return ("stamps look like {} (successive updates {} apart: {:.3g} Hz in {}, slower than any tracker "
                    "in seconds); pass seconds: stamp * {}".format(name, shown, 1.0 / (gap * scale), name, factor))
        # the unit whose reading is nearest a unix time now (1.7e9 s)
        name, _, factor = min(STAMP_UNITS, key=lambda u: abs(math.log10(abs(stamp) * u[1]) - math.log10(1.7e9)))
        return ("stamp {:.6g} is not in seconds (no clock in seconds reads more than {:g}); it looks like {} "
                "since 1970; pass seconds: stamp * {}".format(stamp, MAX_STAMP_S, name, factor))

    def _prune(self):
        cutoff = self._latest - self.history_s
        stale = self._latest - self.stale_after_s
        for tid in list(self._tracks):
            samples = self._tracks[tid].samples
            while samples and samples[0][0] <= cutoff:
                samples.popleft()
            if not samples or samples[-1][0] < stale:
                del self._tracks[tid]
        excess = len(self._tracks) - self.max_tracks
        if excess > 0:
            order = sorted(self._tracks, key=lambda t: (self._tracks[t].last_seen, self._tracks[t].seq))
            for tid in order[:excess]:
                del self._tracks[tid]

    # ------------------------------------------------------------------ grid

    def grid(self):
        """The model grid at the latest stamp: (times (T_obs+1,), ids [A], xy (T_obs+1, A, 2) NaN where
        absent, mask (T_obs+1, A)) over every held track."""
        with self._lock:
            latest = self._latest if self._latest is not None else 0.0
            ids = list(self._tracks)
            counts = np.array([len(self._tracks[tid].samples) for tid in ids], np.int64)
            flat = [row for tid in ids for row in self._tracks[tid].samples]
        times = latest - (self.t_obs - np.arange(self.t_obs + 1)) / self.rate_hz
        if not ids:
            return times, ids, np.full((len(times), 0, 2), np.nan), np.zeros((len(times), 0), bool)
        s = np.array(flat, np.float64).reshape(-1, 3)
        xy, mask = self._resample(s[:, 0], s[:, 1:], counts, times)
        return times, ids, np.transpose(xy, (1, 0, 2)), mask.T

    def _resample(self, ts, pos, counts, times):
        """Positions (A, G, 2) and mask (A, G) of every track at `times` (rules: module docstring).

        ts (N,), pos (N, 2): the samples of all A tracks, track after track (counts (A,) of each),
        stamps increasing within a track. Vectorised over the tracks: one index search over the key
        track * K + time, K wider than any track's time range plus the windows."""
        n_tr, n_g = counts.shape[0], times.shape[0]
        end = np.cumsum(counts)
        start = end - counts
        track = np.repeat(np.arange(n_tr), counts)
        step, eps = 1.0 / self.rate_hz, self.snap_s
        ref = times[-1]
        rel = ts - ref
        lo_rel = min(rel.min(), times[0] - ref) - 2 * step
        big = max(rel.max(), 0.0) - lo_rel + 2 * step + 1.0
        key = track * big + (rel - lo_rel)
        g_key = np.arange(n_tr)[:, None] * big + (times - ref - lo_rel)[None, :]  # (A, G)
        g = np.broadcast_to(times, (n_tr, n_g))
        st, en = start[:, None], end[:, None]

        hi = np.searchsorted(key, g_key - eps, side="left")  # first sample >= g - snap (of this track: in [st, en])
        has_hi, has_lo = hi < en, hi > st
        hi_c = np.where(has_hi, hi, en - 1)
        lo_c = np.where(has_lo, hi - 1, st)
        snap = has_hi & (ts[hi_c] <= g + eps)
        span = ts[hi_c] - ts[lo_c]
        interp = ~snap & has_lo & has_hi & (span <= self.max_gap_s)
        w = np.where(interp, (g - ts[lo_c]) / np.where(span > 0, span, 1.0), 0.0)[..., None]
        out = np.where(snap[..., None], pos[hi_c], pos[lo_c] + w * (pos[hi_c] - pos[lo_c]))
        mask = snap | interp
        if self.resample == "fit" and mask.any():
            self._fit(ts, pos, track, key, g_key, g, snap, hi_c, lo_c, mask, out)
        out[~mask] = np.nan
        return out, mask

    def _fit(self, ts, pos, track, key, g_key, g, snap, hi_c, lo_c, mask, out):
        """Overwrite out where the window of g holds >= 2 samples around g by the local line fit there."""
        half, step, eps = 0.5 / self.rate_hz, 1.0 / self.rate_hz, self.snap_s
        brk = np.ones(ts.shape[0], bool)  # segments: a new one at each track's start and after each gap > max_gap_s
        brk[1:] = (track[1:] != track[:-1]) | (np.diff(ts) > self.max_gap_s)
        seg = np.cumsum(brk) - 1
        anchor = np.where(snap, hi_c, lo_c)  # a sample of g's segment (interpolated: lo, hi are one segment)
        sg = seg[anchor]
        first = np.searchsorted(seg, sg, side="left")
        last = np.searchsorted(seg, sg, side="right") - 1
        lo_off = np.where(snap & (hi_c == last), -step + 2 * eps, -half - eps)  # at its segment's end: a step back
        hi_off = np.where(snap & (hi_c == first), step - 2 * eps, half + eps)  # at its start: a step forward
        wa = np.maximum(np.searchsorted(key, (g_key + lo_off).ravel(), side="left").reshape(g.shape), first)
        wb = np.minimum(np.searchsorted(key, (g_key + hi_off).ravel(), side="right").reshape(g.shape), last + 1)
        cnt = wb - wa
        ok = mask & (cnt >= 2)
        ok[ok] = (ts[wa[ok]] <= g[ok] + eps) & (ts[wb[ok] - 1] >= g[ok] - eps)  # g within its window's span
        if not ok.any():
            return
        wa, c, gu, ref = wa[ok], cnt[ok], g[ok], pos[anchor[ok]]
        j = np.arange(int(c.max()))
        inside = j[None, :] < c[:, None]  # (U, M)
        idx = np.where(inside, wa[:, None] + j[None, :], wa[:, None])
        d = ts[idx] - gu[:, None]  # sample time - grid time
        rel = pos[idx] - ref[:, None, :]  # positions relative to a sample of the window: no cancellation
        cf = c.astype(np.float64)
        t_bar = np.where(inside, d, 0.0).sum(1) / cf
        dc = np.where(inside, d - t_bar[:, None], 0.0)  # centred times, 0 outside the window
        sxx = (dc * dc).sum(1)
        p_bar = np.where(inside[..., None], rel, 0.0).sum(1) / cf[:, None]
        slope = (dc[..., None] * rel).sum(1) / np.where(sxx > 0, sxx, 1.0)[:, None]
        out[ok] = ref + p_bar - slope * t_bar[:, None]  # the line at d = 0

    # ------------------------------------------------------------------ predict

    def predict(self):
        """{track_id: TrackPrediction} at the latest stamp for every track of the latest update."""
        with self._lock:  # a consistent snapshot; the model runs outside the lock (update() may come meanwhile)
            latest, present = self._latest, list(self._present)
            fit_from = (latest or 0.0) - CV_FIT_STEPS / self.rate_hz - self.snap_s
            recent = {tid: _since(self._tracks[tid].samples, fit_from) for tid in present}
            times, ids, xy, mask = self.grid()
            ox, oy = origin = self._local_origin(xy[mask])
        out = {}
        if not present:
            return out
        model_pred = {}
        f, a = np.nonzero(mask)  # the grid as rows on the k / rate grid (k <= 0), agents by index
        if f.size:
            t_rows = (f - self.t_obs) / self.rate_hz
            x, y = xy[f, a, 0], xy[f, a, 1]
            if origin != (0.0, 0.0):  # float64, before the runtime's float32 (module docstring)
                x, y = x - ox, y - oy
            w = self.model.windows_from_tracks(t_rows, a, x, y, self.min_obs)
            sel = w["ids"]
            if sel.size:
                shift = np.array([ox, oy]) + w["origin"]  # w["origin"]: (0, 0) here (the rows lie within 1 km)
                moved = bool(np.any(shift != 0.0))
                if self.model.model_cfg["modes"]:  # a mixture: every mode (module docstring, "Mixture models")
                    mix = self.model.predict_mixture(w["obs_xy"], w["obs_mask"], w["ctx"], w.get("nbr"),
                                                     w.get("nbr_mask"), w.get("scene_noise"))
                    logits, weights, means, covs = mix["logits"], mix["weights"], mix["means"], mix["covs"]
                    if moved:  # means move with the origin; covariances do not
                        means = means + shift
                    best = np.argmax(weights, axis=-1)
                else:
                    pred, logits = self.model.predict_windows(w)
                    if moved:
                        pred = pred + shift
                for i, ai in enumerate(sel.tolist()):
                    context = None
                    if self.model.kind == "context":
                        context = self.model.context_classes[int(np.argmax(logits[i]))]
                    if self.model.model_cfg["modes"]:
                        b = int(best[i])
                        model_pred[ids[ai]] = (means[i, b], context, (covs[i, b], means[i], weights[i], covs[i]))
                    else:
                        model_pred[ids[ai]] = (pred[i], context, ())
        t_future = latest + np.arange(1, self.t_pred + 1) / self.rate_hz
        steps = np.arange(1, self.t_pred + 1, dtype=np.float64)[:, None] / self.rate_hz
        for tid in present:
            if tid in model_pred:
                p, context, mix = model_pred[tid]
                if np.all(np.isfinite(p)) and all(np.all(np.isfinite(m)) for m in mix):
                    out[tid] = TrackPrediction(tid, t_future.copy(), p, "model", context, *mix)
                    continue
                self._count("non-finite model output")
            s = np.array(recent[tid], np.float64)  # (n, 3) stamp, x, y; the latest sample last
            gaps = np.flatnonzero(np.diff(s[:, 0]) > self.max_gap_s)
            if gaps.size:  # the current segment only
                s = s[gaps[-1] + 1:]
            vel = np.zeros(2)
            if s.shape[0] >= 2:
                dt = s[:, 0] - s[-1, 0]  # <= 0, relative to the latest: no cancellation with unix stamps
                dc = dt - dt.mean()
                sxx = float(np.sum(dc * dc))
                if sxx > 0:
                    vel = np.sum(dc[:, None] * (s[:, 1:] - s[-1, 1:]), axis=0) / sxx
            xy_cv = s[-1, 1:][None, :] + steps * vel[None, :]
            if not np.all(np.isfinite(xy_cv)):
                self._count("non-finite output dropped")
                continue
            out[tid] = TrackPrediction(tid, t_future.copy(), xy_cv, "constant_velocity", None)
        return out

    def _local_origin(self, pts):
        """The origin for the held positions pts (n, 2) (module docstring, "Map frames far from (0, 0)"); under the lock."""
        if pts.shape[0] == 0:
            return self._origin
        ox, oy = self._origin
        if max(np.max(np.abs(pts[:, 0] - ox)), np.max(np.abs(pts[:, 1] - oy))) <= LOCAL_EXTENT_M:
            return self._origin
        if np.max(np.abs(pts)) <= LOCAL_EXTENT_M:
            self._origin = (0.0, 0.0)
        else:
            lo, hi = pts.min(axis=0), pts.max(axis=0)
            self._origin = (float(np.round(0.5 * (lo[0] + hi[0]))), float(np.round(0.5 * (lo[1] + hi[1]))))
        return self._origin

    def _count(self, reason):
        with self._lock:
            self.fallbacks[reason] += 1
