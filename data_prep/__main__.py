"""Command line: python -m data_prep {simulate,prepare,info} ...

  simulate  write the embedded crowd simulation as a raw-track CSV (+ kinds JSON)
  prepare   raw-track CSV -> DIR/{train,val,test}.npz (context features, windows, labels)
  info      print the metadata and array shapes of a prepared .npz
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


def _cfg(path):
    from ctxjax import config as config_lib

    return config_lib.load(path) if path else config_lib.Config()


def cmd_simulate(args) -> None:
    from data_prep.simulate import simulate
    from data_prep.tracks import atomic_write, write_tracks_csv

    cfg = _cfg(args.config)
    tracks, kinds = simulate(cfg.sim, progress=True)
    out = Path(args.out)
    write_tracks_csv(tracks, out)
    kinds_path = out.with_suffix(".kinds.json")
    atomic_write(kinds_path, lambda tmp: Path(tmp).write_text(json.dumps(kinds, indent=1, sort_keys=True)))
    print(f"{out}: {len(tracks)} rows, {tracks['scene'].nunique()} scenes, "
          f"{tracks.groupby('scene')['id'].nunique().sum()} tracks at {cfg.sim.rate_hz} Hz; kinds in {kinds_path}")


def cmd_prepare(args) -> None:
    from data_prep import prepare as prep
    from data_prep.tracks import read_tracks_csv

    cfg = _cfg(args.config)
    tracks = read_tracks_csv(args.input)
    kinds = json.loads(Path(args.kinds).read_text()) if args.kinds else None
    splits = prep.prepare(tracks, cfg.data, str(Path(args.input).resolve()), kinds, progress=True)
    paths = prep.write_prepared(args.out, splits)
    t = tracks["t"]
    print(f"{args.input}: {tracks['scene'].nunique()} scenes, {tracks.groupby('scene')['id'].nunique().sum()} tracks, "
          f"{t.max() - t.min():.1f} s span, {cfg.data.rate_hz} Hz, windows {cfg.data.t_obs}+{cfg.data.t_pred} steps")
    print(prep.summary(splits))
    print("wrote " + ", ".join(str(p) for p in paths.values()))


def cmd_info(args) -> None:
    from data_prep import tensors

    arrays, meta = tensors.load(args.file)
    print(json.dumps(meta, indent=1, sort_keys=True))
    for k, a in arrays.items():
        print(f"{k:12s} {str(a.dtype):8s} {a.shape}")


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m data_prep", description=__doc__.splitlines()[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter, epilog=__doc__)
    sub = parser.add_subparsers(dest="cmd", required=True)
    p = sub.add_parser("simulate", help="write the simulated default data as a raw-track CSV")
    p.add_argument("--out", required=True, help="output CSV (columns scene,t,id,x,y); kinds go to OUT.kinds.json")
    p.add_argument("--config", help="config file (its [sim] section is used); default: the default config")
    p.set_defaults(fn=cmd_simulate)
    p = sub.add_parser("prepare", help="raw-track CSV -> prepared train/val/test .npz")
    p.add_argument("--input", required=True, help="raw-track CSV with header scene,t,id,x,y (t in s, x/y in m)")
    p.add_argument("--out", required=True, help="output directory for train.npz, val.npz, test.npz")
    p.add_argument("--kinds", help="optional JSON {scene: kind} with the true scene kinds (simulated data)")
    p.add_argument("--config", help="config file (its [data] section is used); default: the default config")
    p.set_defaults(fn=cmd_prepare)
    p = sub.add_parser("info", help="describe a prepared .npz")
    p.add_argument("file")
    p.set_defaults(fn=cmd_info)
    args = parser.parse_args(argv)

    from data_prep.tensors import TensorFileError
    from data_prep.tracks import TrackFileError

    try:
        args.fn(args)
    except (TrackFileError, TensorFileError, FileNotFoundError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
