"""Converters from dataset formats to the raw-track table; one module per format.

Every converter module defines:
    NAME            the format's name on the command line (python -m data_prep NAME ...)
    HELP            one line for --help
    add_arguments(parser)  its own command-line options (argparse), each with a default and help
    read(path, **options) -> pandas.DataFrame
        the raw-track table: columns scene (str), t (float, seconds), id (int64), x, y (float, metres),
        and optionally heading (float, rad); times as recorded (resampling comes after, in
        data_prep/resample.py); rows in any order. Every problem raises
        data_prep.tracks.TrackFileError with a one-line message "<file>[:<line or message>]: <problem>".
        `options` are the parsed values of add_arguments, by their argparse dest names.
"""
from __future__ import annotations

import importlib

MODULES = ("eth_ucy", "thor", "magni", "trajnetpp", "generic", "jrdb", "atc", "mcap_tracks")


def get(name: str):
    """The converter module for a format name."""
    for mod in MODULES:
        m = importlib.import_module(f"data_prep.formats.{mod}")
        if m.NAME == name:
            return m
    raise ValueError(f"unknown format {name!r}")


def available():
    """{NAME: module} of every converter that imports."""
    out = {}
    for mod in MODULES:
        try:
            m = importlib.import_module(f"data_prep.formats.{mod}")
        except ImportError:
            continue
        out[m.NAME] = m
    return out
