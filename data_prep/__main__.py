"""Command line: python -m data_prep COMMAND ...

  <format>  convert a dataset (eth_ucy, thor, magni, trajnetpp, generic, jrdb, atc, mcap), resample it
            to the model rate and write DIR/{train,val,test}.npz; `python -m data_prep <format> --help`
  prepare   raw-track CSV (scene,t,id,x,y) -> DIR/{train,val,test}.npz
  shard     raw-track CSV files -> DIR/{train,val,test}/ shards read lazily in training, a worker per file
  simulate  write the embedded crowd simulation as a raw-track CSV (+ kinds JSON)
  info      print the metadata and array shapes of a prepared .npz or of a sharded split folder

Outputs are all or nothing: written in a temporary file or folder beside --out and moved into place when
complete (an existing --out folder keeps its other files), with the mode the umask gives (022: 0644). An
--out that cannot be written (a file, no permission, a full disk) is one line naming it and the cause, exit 2.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path


def _cfg(path):
    from configs import schema as config_lib

    return config_lib.load(path) if path else config_lib.Config()


def _kinds(path):
    """The {scene: kind} JSON of --kinds, or None; TrackFileError naming the file when it is not one."""
    from data_prep.tracks import TrackFileError, read_text

    if not path:
        return None
    try:
        kinds = json.loads(read_text(Path(path)))
    except ValueError as e:
        if isinstance(e, TrackFileError):
            raise
        raise TrackFileError(f"{path}: not valid JSON ({e})") from None
    if not isinstance(kinds, dict):
        raise TrackFileError(f"{path}: must be a JSON object {{scene: kind}}, got {type(kinds).__name__}")
    return kinds


def _check_out(out, folder: bool = True) -> None:
    """Refuse an --out that cannot be one before the work rather than after it: a file where the output folder
    goes, a folder where the output file goes, or a file among its parents (export.files.OutputError, one line)."""
    from export.files import OutputError

    out = Path(out)
    if out.exists() and out.is_dir() != folder:
        raise OutputError(f"{out}: cannot write (it is a {'file, not a folder' if folder else 'folder'})")
    above = next((p for p in out.parents if p.exists()), None)
    if above is not None and not above.is_dir():
        raise OutputError(f"{out}: cannot write ({above} is a file, not a folder)")


def cmd_simulate(args) -> None:
    from data_prep.simulate import simulate
    from data_prep.tracks import write_tracks_csv

    cfg = _cfg(args.config)
    _check_out(args.out, folder=False)
    tracks, kinds = simulate(cfg.sim, progress=True)
    out = Path(args.out)
    kinds_path = out.with_suffix(".kinds.json")
    text = json.dumps(kinds, indent=1, sort_keys=True)
    write_tracks_csv(tracks, out, extra={kinds_path: lambda tmp: Path(tmp).write_text(text)})  # both or neither
    print(f"{out}: {len(tracks)} rows, {tracks['scene'].nunique()} scenes, "
          f"{tracks.groupby('scene')['id'].nunique().sum()} tracks at {cfg.sim.rate_hz} Hz; kinds in {kinds_path}")


def _summary(splits, data_cfg, seconds) -> None:
    from data_prep import prepare as prep

    print(f"rate {data_cfg.rate_hz} Hz, windows {data_cfg.t_obs}+{data_cfg.t_pred} steps "
          f"({data_cfg.t_obs / data_cfg.rate_hz:.1f} s + {data_cfg.t_pred / data_cfg.rate_hz:.1f} s), {seconds:.1f} s")
    print(prep.summary(splits))


def cmd_prepare(args) -> None:
    from data_prep import prepare as prep
    from data_prep.tracks import read_tracks_csv

    cfg = _cfg(args.config)
    _check_out(args.out)
    t0 = time.time()
    tracks = read_tracks_csv(args.input)
    kinds = _kinds(args.kinds)
    splits = prep.prepare(tracks, cfg.data, str(Path(args.input).resolve()), kinds, progress=True)
    paths = prep.write_prepared(args.out, splits)
    t = tracks["t"]
    print(f"{args.input}: {tracks['scene'].nunique()} scenes, {tracks.groupby('scene')['id'].nunique().sum()} tracks, "
          f"{t.max() - t.min():.1f} s span")
    _summary(splits, cfg.data, time.time() - t0)
    print("wrote " + ", ".join(str(p) for p in paths.values()))


def cmd_shard(args) -> None:
    from data_prep import parallel

    cfg = _cfg(args.config)
    _check_out(args.out)
    t0 = time.time()
    files = parallel.input_files(args.input)
    kinds = _kinds(args.kinds)
    res = parallel.prepare_shards(files, args.out, cfg.data, kinds, workers=args.workers, shard_rows=args.shard_rows,
                                  progress=True)
    print(f"{len(files)} files, rate {cfg.data.rate_hz} Hz, windows {cfg.data.t_obs}+{cfg.data.t_pred} steps, "
          f"{time.time() - t0:.1f} s; largest worker peak RSS {max(res['worker_peak_rss_kib']) / 1024:.0f} MiB")
    print(parallel.summary(args.out))
    print("wrote " + ", ".join(str(Path(args.out) / s) for s in res["splits"]))


def cmd_info(args) -> None:
    from data_prep import shards, tensors

    if Path(args.file).is_dir():
        arrays = shards.ShardedSplit(args.file)
        meta = arrays.meta
        print(f"{arrays.n_windows} windows in {len(arrays.shards)} shards")
    else:
        arrays, meta = tensors.load(args.file)
    print(json.dumps(meta, indent=1, sort_keys=True))
    for k, a in arrays.items():
        print(f"{k:12s} {str(a.dtype):8s} {a.shape}")


COMMON = ("input", "out", "config", "rate_hz", "t_obs", "t_pred", "stride", "min_obs", "max_gap_s", "test_windows", "fn",
          "cmd", "format_module", "format_dests")


def cmd_format(args) -> None:
    from data_prep import prepare as prep
    from data_prep.load import prepare_raw

    cfg = _cfg(args.config).data
    overrides = {k: getattr(args, k) for k in ("rate_hz", "t_obs", "t_pred", "stride", "min_obs", "max_gap_s",
                                                "test_windows") if getattr(args, k) is not None}
    options = {d: getattr(args, d) for d in args.format_dests if d not in COMMON}
    data_cfg = dataclasses.replace(cfg, source=args.format_module.NAME, path=str(args.input), options=options, **overrides)
    _check_out(args.out)
    t0 = time.time()
    splits = prepare_raw(data_cfg, progress=True, log=lambda m: print(f"{args.input}: {m}"))
    paths = prep.write_prepared(args.out, splits)
    _summary(splits, data_cfg, time.time() - t0)
    print("wrote " + ", ".join(str(p) for p in paths.values()))


def _add_window_options(p) -> None:
    g = p.add_argument_group("windows (default: the config's [data] section)")
    g.add_argument("--rate-hz", dest="rate_hz", type=float, help="model rate the tracks are resampled to [Hz]")
    g.add_argument("--t-obs", dest="t_obs", type=int, help="observed steps per window")
    g.add_argument("--t-pred", dest="t_pred", type=int, help="predicted steps per window")
    g.add_argument("--stride", type=int, help="window stride [steps]")
    g.add_argument("--min-obs", dest="min_obs", type=int, help="fewest observed steps an agent needs")
    g.add_argument("--max-gap-s", dest="max_gap_s", type=float, help="split a track where samples are further apart [s]")
    g.add_argument("--test-windows", dest="test_windows", choices=("train", "standard"),
                   help="test-split windows: the training rules, or 'standard' (Social-GAN ETH/UCY loader; eth_ucy with "
                        "--fold on the leave-one-out root)")


def build_parser() -> argparse.ArgumentParser:
    from data_prep import formats
    from data_prep.parallel import SHARD_ROWS

    parser = argparse.ArgumentParser(prog="python -m data_prep", description=__doc__.splitlines()[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter, epilog=__doc__)
    sub = parser.add_subparsers(dest="cmd", required=True)
    for name, module in formats.available().items():
        p = sub.add_parser(name, help=module.HELP, description=module.HELP, conflict_handler="resolve")
        p.add_argument("--input", required=True, help="input file or folder")
        p.add_argument("--out", required=True, help="output directory for train.npz, val.npz, test.npz")
        p.add_argument("--config", help="config file whose [data] section gives the defaults; default: the default config")
        before = {a.dest for a in p._actions}
        module.add_arguments(p)
        dests = [a.dest for a in p._actions if a.dest not in before]
        _add_window_options(p)  # after the format's own, so a shared name (e.g. atc's --rate-hz) means the model rate
        p.set_defaults(fn=cmd_format, format_module=module, format_dests=dests)
    p = sub.add_parser("prepare", help="raw-track CSV (scene,t,id,x,y) -> prepared train/val/test .npz")
    p.add_argument("--input", required=True, help="raw-track CSV with header scene,t,id,x,y (t in s, x/y in m)")
    p.add_argument("--out", required=True, help="output directory for train.npz, val.npz, test.npz")
    p.add_argument("--kinds", help="optional JSON {scene: kind} with the true scene kinds (simulated data)")
    p.add_argument("--config", help="config file (its [data] section is used); default: the default config")
    p.set_defaults(fn=cmd_prepare)
    p = sub.add_parser("shard", help="raw-track CSV files -> sharded train/val/test folders, prepared in parallel",
                       description="Prepare raw-track CSV files (header scene,t,id,x,y; a scene must lie in one file) "
                                   "with a process per file into DIR/{train,val,test}/: index.json + shard-NNNNN/ "
                                   "folders of uncompressed .npy (data_prep/shards.py), the same windows in the same "
                                   "order as `prepare` on the same tracks. Read them with "
                                   "DataConfig(source='shards', path=DIR).")
    p.add_argument("--input", required=True, nargs="+", help="raw-track CSV files, or folders of them (*.csv)")
    p.add_argument("--out", required=True, help="output directory for the train/, val/ and test/ shard folders")
    p.add_argument("--kinds", help="optional JSON {scene: kind} with the true scene kinds (simulated data)")
    p.add_argument("--config", help="config file (its [data] section is used); default: the default config")
    p.add_argument("--workers", type=int, default=None,
                   help="worker processes, at most one per file (default: os.cpu_count())")
    p.add_argument("--shard-rows", dest="shard_rows", type=int, default=SHARD_ROWS,
                   help="agent-windows per shard; each worker holds up to this many per split before writing "
                        "(default: %(default)s)")
    p.set_defaults(fn=cmd_shard)
    p = sub.add_parser("simulate", help="write the simulated default data as a raw-track CSV")
    p.add_argument("--out", required=True, help="output CSV (columns scene,t,id,x,y); kinds go to OUT.kinds.json")
    p.add_argument("--config", help="config file (its [sim] section is used); default: the default config")
    p.set_defaults(fn=cmd_simulate)
    p = sub.add_parser("info", help="describe a prepared .npz or a sharded split folder (DIR/train)")
    p.add_argument("file")
    p.set_defaults(fn=cmd_info)
    return parser


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)

    from data_prep.tensors import TensorFileError
    from data_prep.tracks import TrackFileError

    try:
        args.fn(args)
    except (TrackFileError, TensorFileError, OSError, ValueError) as e:
        # OSError: export.files.OutputError ("<out>: cannot write (<cause>)": a file where the output folder should be,
        # no permission, a full disk; nothing was left behind) or an input the system refused to read
        print(f"error: {' '.join(str(e).split()) or type(e).__name__}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
