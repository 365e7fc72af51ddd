"""Helpers shared by several test modules (imported as `_util`; pytest puts tests/ on sys.path)."""
from __future__ import annotations

import ast
import os
from pathlib import Path

import pytest

from data_prep.tracks import TrackFileError

ROOT = Path(__file__).resolve().parents[1]


def shared_data() -> Path:
    """../shared/data (or $CTXJAX_SHARED_DATA); skips the test, naming the path, when it is absent."""
    env = os.environ.get("CTXJAX_SHARED_DATA")
    path = Path(env) if env else ROOT.parent / "shared" / "data"
    if not path.is_dir():
        pytest.skip(f"shared data not found at {path}")
    return path


def import_roots(path) -> set:
    """Top-level module names a Python file imports."""
    roots = set()
    for node in ast.walk(ast.parse(Path(path).read_text())):
        if isinstance(node, ast.Import):
            roots.update(a.name.split(".")[0] for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            roots.add((node.module or "").split(".")[0])
    return roots


def refused(fn, *args, **kwargs) -> str:
    """The one-line TrackFileError message of fn(*args, **kwargs)."""
    with pytest.raises(TrackFileError) as e:
        fn(*args, **kwargs)
    msg = str(e.value)
    assert "\n" not in msg
    return msg
