"""GitHub markdown tables and their CSV twins: the one table writer of eval/ (no extra dependency).

    markdown_rows(header, rows)   cells given as they are shown
    markdown(df, ...)             a DataFrame: floats as floatfmt (".3f"), ints and everything else as str; with
                                  nonfinite="–" a NaN or inf float shows as that (else as Python formats it: nan),
                                  bold={column: "min" | "max"} marks the best value of those columns
    write_table(df, path_base)    path_base.csv and path_base.md, both or neither
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd


def markdown_rows(header, rows) -> str:
    lines = ["| " + " | ".join(str(c) for c in header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(str(c) for c in r) + " |" for r in rows]
    return "\n".join(lines)


def cell(v, floatfmt: str = ".3f", nonfinite: str | None = None) -> str:
    if isinstance(v, (bool, np.bool_)):
        return str(v)
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    if isinstance(v, (float, np.floating)):
        return nonfinite if nonfinite is not None and not np.isfinite(v) else format(v, floatfmt)
    return str(v)


def markdown(df: pd.DataFrame, floatfmt: str = ".3f", index: bool = False, bold: dict | None = None,
             nonfinite: str | None = None) -> str:
    """df as GitHub markdown (see the module docstring); index=True shows the index as the first column."""
    if index:
        df = df.reset_index()
    cols = list(df.columns)
    best = {}
    for c, how in (bold or {}).items():
        vals = pd.to_numeric(df[c], errors="coerce")
        if vals.notna().sum() > 1:
            best[c] = cell(vals.min() if how == "min" else vals.max(), floatfmt, nonfinite)
    rows = []
    for _, r in df.iterrows():
        cells = []
        for c in cols:
            text = cell(r[c], floatfmt, nonfinite)
            if c in best and isinstance(r[c], (float, np.floating)) and np.isfinite(r[c]) and text == best[c]:
                text = f"**{text}**"
            cells.append(text)
        rows.append(cells)
    return markdown_rows(cols, rows)


def write_table(df: pd.DataFrame, path_base: Path, index: bool = False, lead: str = "") -> tuple[Path, Path]:
    """Write df as path_base.csv and path_base.md (lead, then the markdown table), both or neither
    (export.files.atomic_write_all; OutputError naming the file when it cannot be written)."""
    from export.files import atomic_write_all

    csv = path_base.with_suffix(".csv")
    md = path_base.with_suffix(".md")
    text = lead + markdown(df, index=index) + "\n"
    atomic_write_all({csv: lambda tmp: df.to_csv(tmp, index=index), md: lambda tmp: Path(tmp).write_text(text)})
    return csv, md


def write_folder(out: Path, df: pd.DataFrame, md: str, stem: str, figures: dict) -> list:
    """OUT/stem.csv (df), OUT/stem.md (md) and each figure {file name: plot(path)} into the folder out, all or
    nothing (export.files.output_folder; OutputError naming out when it cannot be written); returns the paths."""
    from export.files import output_folder

    out = Path(out)
    with output_folder(out) as tmp:
        df.to_csv(tmp / f"{stem}.csv", index=False)
        (tmp / f"{stem}.md").write_text(md)
        for name, draw in figures.items():
            draw(tmp / name)
    return [out / f"{stem}.md", out / f"{stem}.csv", *[out / name for name in figures]]


def wrote(paths: list) -> str:
    """"wrote A, B and C" """
    names = [str(p) for p in paths]
    return "wrote " + (", ".join(names[:-1]) + " and " + names[-1] if len(names) > 1 else names[0])


def publish(out: Path, df: pd.DataFrame, md: str, stem: str, figures: dict) -> int:
    """A command's last step: write_folder, then print the table and what was written; 0, or 2 with the
    one-line error (OutputError naming the folder) on stderr."""
    import sys

    try:
        paths = write_folder(out, df, md, stem, figures)
    except OSError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(md)
    print(wrote(paths))
    return 0
