"""Main job: simulate (or read) data, prepare, train both models, evaluate, export.

    python train.py                                   # default config, work dir runs/default
    python train.py --config configs/smoke.py --workdir /tmp/smoke
    python train.py --config configs/smoke.py --set train.seed=1 model.neighbours=4 --workdir /tmp/smoke_s1
"""
from __future__ import annotations

import argparse
import sys


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0], formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--config", default="configs/default.py", help="config file (Python with get_config(), or config.json)")
    parser.add_argument("--workdir", default="runs/default", help="work dir: data, checkpoints, metrics, tables, exports; "
                        "an interrupted run resumes from it")
    parser.add_argument("--no-progress", action="store_true", help="no progress bars")
    from configs import schema as config_lib

    config_lib.add_set_argument(parser)
    args = parser.parse_args(argv)

    from ctxjax.checkpoints import CheckpointError
    from eval.pipeline import run
    from ctxjax.train import NonFiniteLossError
    from data_prep.tensors import TensorFileError
    from data_prep.tracks import TrackFileError
    from eval.tables import markdown

    try:
        cfg = config_lib.load(args.config, args.set)
        result = run(cfg, args.workdir, progress=not args.no_progress)
    except (TrackFileError, TensorFileError, CheckpointError, NonFiniteLossError, OSError, ValueError) as e:
        # every input problem (config, data, a training that produced no usable model, a work dir whose checkpoints
        # cannot be used or that another training holds, an output that cannot be written): one line, exit 2
        print(f"error: {' '.join(str(e).split()) or type(e).__name__}", file=sys.stderr)
        return 2
    print("\nTest split:\n" + markdown(result["table"]))
    if result["agreement"] is not None:
        print("\nContext label rule vs true scene kind (test split, agent-windows):\n"
              + markdown(result["agreement"].reset_index().rename(columns={"index": ""}), ".0f"))
    for kind, path in result["exports"].items():
        print(f"exported {kind} model: {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
