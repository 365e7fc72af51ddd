"""The robot's online recalibration, per tracker update: python -m eval.bench.recalibrate [--people 20] [--modes 6]

A synthetic stream: --people people walking straight with 0.05 m jitter per axis, a tracker at --hz updates a
second for --seconds, and at every update a mixture prediction per person (--modes modes, t_pred 12 at 2.5 Hz,
random weights and means around the truth, spreads growing with the horizon), as online.Predictor.predict would
give. Each update runs what export/robot/recalibrate.OnlineRecalibrator adds to a tick in the ROS node (observe
the rows, record the predictions, the radius of the recalibrated 90 % ellipses) and is timed per part, after a
warm-up of --warmup seconds (the rank history filling). Prints a markdown table of median / p95 / max [ms] per
part and for the sum, beside the outcomes ranked, for the shipped settings (recalibrate.PRIOR_WINDOWS, HISTORY,
GAMMA) and, on the same stream in the same run, for those before (BEFORE: 100 windows, a ring of 2000 ranks, no
ACI). The network's own tick: python -m eval.bench.runtime.
"""
from __future__ import annotations

import argparse
import sys
import time

import numpy as np


BEFORE = {"prior_windows": 100.0, "history": 2000, "gamma": 0.0}  # the online estimate's settings before ACI


def run(people: int, modes: int, hz: float, seconds: float, warmup: float, seed: int = 0, **settings) -> dict:
    """{"parts": {part: [ms per timed update]}, "outcomes": (12,)}; settings: OnlineRecalibrator's prior_windows,
    history, gamma (default the shipped ones)."""
    from export.robot.online import TrackPrediction
    from export.robot.recalibrate import OnlineRecalibrator

    rng = np.random.default_rng(seed)
    t_pred, rate = 12, 2.5
    cal = OnlineRecalibrator(t_pred, rate, **settings)
    pos, vel = rng.normal(size=(people, 2)) * 5.0, rng.normal(size=(people, 2))
    spread = np.eye(2) * 0.1 * (1 + np.arange(t_pred))[:, None, None]
    parts = {"observe": [], "record": [], "radius": []}
    for tick in range(int(seconds * hz)):
        s = tick / hz
        xy = pos + vel * s + rng.normal(size=(people, 2)) * 0.05
        rows = [(i, xy[i, 0], xy[i, 1]) for i in range(people)]
        t = s + np.arange(1, t_pred + 1) / rate
        preds = {}
        for i in range(people):
            means = xy[i] + vel[i] * (t - s)[None, :, None] + rng.normal(size=(modes, 1, 2)) * 0.3
            covs = np.broadcast_to(spread, (modes, t_pred, 2, 2))
            preds[i] = TrackPrediction(i, t, means[0], "model", None, covs[0], means, rng.dirichlet(np.ones(modes)), covs)
        t0 = time.perf_counter()
        cal.observe(s, rows)
        t1 = time.perf_counter()
        cal.record(preds)
        t2 = time.perf_counter()
        cal.radius2(0.9)
        t3 = time.perf_counter()
        if s >= warmup:
            for name, dt in (("observe", t1 - t0), ("record", t2 - t1), ("radius", t3 - t2)):
                parts[name].append(dt * 1e3)
    parts["whole"] = list(np.sum([parts[k] for k in ("observe", "record", "radius")], axis=0))
    return {"parts": parts, "outcomes": cal.outcomes()}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m eval.bench.recalibrate", description=__doc__.splitlines()[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter, epilog=__doc__)
    parser.add_argument("--people", type=int, default=20)
    parser.add_argument("--modes", type=int, default=6)
    parser.add_argument("--hz", type=float, default=15.0, help="tracker updates per second")
    parser.add_argument("--seconds", type=float, default=120.0, help="stream length")
    parser.add_argument("--warmup", type=float, default=30.0, help="seconds not timed at the start")
    args = parser.parse_args(argv)
    if args.people < 1 or args.modes < 1 or not args.hz > 0 or not args.seconds > args.warmup >= 0:
        print("error: --people, --modes >= 1, --hz > 0 and --seconds > --warmup >= 0 needed", file=sys.stderr)
        return 2
    from export.robot import recalibrate

    shipped = {"prior_windows": recalibrate.PRIOR_WINDOWS, "history": recalibrate.HISTORY, "gamma": recalibrate.GAMMA}
    settings = {"shipped": shipped, "before": BEFORE}
    runs = {name: run(args.people, args.modes, args.hz, args.seconds, args.warmup, **kw) for name, kw in settings.items()}
    print(f"online recalibration, {args.people} people, K = {args.modes}, {args.hz:g} Hz tracker, "
          f"{len(runs['shipped']['parts']['whole'])} updates timed, the same stream for both settings")
    print()
    print("| settings (prior windows, history, gamma) | part | median [ms] | p95 [ms] | max [ms] | outcomes per step held |")
    print("|---|---|---|---|---|---|")
    for name, r in runs.items():
        kw = settings[name]
        label = f"{name} ({kw['prior_windows']:g}, {kw['history']}, {kw['gamma']:g})"
        held = f"{r['outcomes'].min()}-{r['outcomes'].max()}"
        for part, v in r["parts"].items():
            print(f"| {label} | {part} | {np.median(v):.3f} | {np.percentile(v, 95):.3f} | {np.max(v):.3f} | {held} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
