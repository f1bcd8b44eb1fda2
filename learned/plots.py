"""The paper's training figure (Fig. 3): per-agent reward and Gompertz delta vs runs.

From the ``metrics.csv`` of a DA-PPO and an SA-PPO training run (see
:mod:`learned.train`), draws two panels against the training runs: the
per-agent training reward r_i (top) and the per-agent Gompertz delta_i of
Remark 1 (bottom), DA-PPO solid, SA-PPO dashed, one colour per agent,
smoothed by a moving average over ``window`` updates. Uses matplotlib's Agg
canvas directly (no display, no global backend switch).

Command line::

    python -m learned.plots --da runs/da-ppo-seed0/metrics.csv \\
        --sa runs/sa-ppo-seed0/metrics.csv --out reward.png
"""

from __future__ import annotations

import argparse
import csv
import os
import re
import sys
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from mapopt.storage import atomic_write
from mapopt.validation import Integer, validate

#: A cell of ``metrics.csv`` as :mod:`learned.train` writes it: a decimal number, or
#: ``nan``/``inf`` (``explained_variance`` is NaN when the returns do not vary). Python's
#: ``float`` alone would also read ``1_000``, `` 1 `` or ``infinity``.
_CELL = re.compile(r"[+-]?(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?|[+-]?(?:nan|inf)")


def read_metrics(path: str | os.PathLike) -> dict[str, np.ndarray]:
    """The columns of a training ``metrics.csv`` as float arrays.

    ``path`` a str or os.PathLike naming a regular file (``TypeError`` for another type,
    ``ValueError`` naming ``path`` for a missing file, a directory, no header or no row,
    a row with a missing or an extra cell, or a cell that is not a number).
    """
    if not isinstance(path, str | os.PathLike) or not isinstance(os.fspath(path), str):
        raise TypeError(f"path={path!r} is invalid: must be a path (str or os.PathLike)")
    file = Path(path)
    if not os.fspath(path) or not file.is_file():
        why = "empty" if not os.fspath(path) else "a directory" if file.is_dir() else "no file"
        raise ValueError(f"path={str(path)!r} is invalid: must be a metrics.csv file ({why})")
    with file.open(newline="") as fh:
        reader = csv.reader(fh)
        header = next(reader, None)
        rows = list(reader)
    if not header or not rows:
        raise ValueError(f"path={str(path)!r} is invalid: must hold a header and metrics rows")
    if len(set(header)) != len(header):
        raise ValueError(f"path={str(path)!r} is invalid: its header repeats a column")
    for line, row in enumerate(rows, start=2):
        if len(row) != len(header):
            raise ValueError(
                f"path={str(path)!r} is invalid: line {line} has {len(row)} cells, the header "
                f"{len(header)} (a missing or an extra column)"
            )
        for column, cell in zip(header, row, strict=True):
            if not _CELL.fullmatch(cell):
                raise ValueError(
                    f"path={str(path)!r} is invalid: line {line}, column {column!r} holds "
                    f"{cell!r}, not a number"
                )
    return {k: np.array([float(r[i]) for r in rows]) for i, k in enumerate(header)}


def _smooth(y: np.ndarray, window: int) -> np.ndarray:
    if window <= 1 or y.size < 2:
        return y
    w = min(window, y.size)
    c = np.cumsum(np.insert(y, 0, 0.0))
    out = np.empty_like(y)
    for i in range(y.size):  # trailing mean over the last w updates (fewer at the start)
        lo = max(0, i + 1 - w)
        out[i] = (c[i + 1] - c[lo]) / (i + 1 - lo)
    return out


def plot_training_rewards(
    runs: dict[str, str | Path],
    out_path: str | Path,
    *,
    window: int = 5,
    d0_delta: float | None = None,
    root: str | Path | None = None,
) -> Path:
    """Draw the figure for ``runs`` (label -> metrics.csv) and save it to ``out_path``.

    ``root`` (default ``out_path``'s directory): the directory the write walks from without
    following a link (:func:`mapopt.storage.atomic_write`).

    Labels are free (e.g. ``{"DA-PPO": ..., "SA-PPO": ...}``); the first run is
    drawn solid, the next dashed, then dotted. ``d0_delta`` draws a reference
    line on the delta panel (e.g. delta at d = d_0, 0.669 by default config).
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    if not runs:
        raise ValueError("no training runs to plot")
    window = validate("window", window, Integer(1))
    fig = Figure(figsize=(7.0, 6.0))
    FigureCanvasAgg(fig)
    ax_r, ax_d = fig.subplots(2, 1, sharex=True)
    styles = ["-", "--", ":", "-."]
    colours = ["C0", "C1", "C2", "C3", "C4", "C5", "C6", "C7", "C8", "C9"]
    for k, (label, path) in enumerate(runs.items()):
        m = read_metrics(path)
        x = m["runs_done"]
        agents = sorted(int(c.rsplit("_", 1)[1]) for c in m if c.startswith("reward_agent_"))
        for i in agents:
            style = dict(ls=styles[k % len(styles)], color=colours[i % len(colours)], lw=1.2)
            ax_r.plot(
                x, _smooth(m[f"reward_agent_{i}"], window), label=f"{label} agent {i}", **style
            )
            ax_d.plot(
                x, _smooth(m[f"delta_agent_{i}"], window), label=f"{label} agent {i}", **style
            )
    ax_r.axhline(0.0, color="0.6", lw=0.8)
    if d0_delta is not None:
        ax_d.axhline(d0_delta, color="0.6", lw=0.8, ls=":", label="delta at d_0")
    ax_r.set_ylabel("training reward $r_i$")
    ax_d.set_ylabel(r"Gompertz $\delta_i$")
    ax_d.set_xlabel("training runs")
    ax_r.legend(fontsize=7, ncol=2)
    ax_d.legend(fontsize=7, ncol=2)
    ax_r.grid(alpha=0.3)
    ax_d.grid(alpha=0.3)
    fig.suptitle(f"Training rewards (moving average over {window} updates)")
    fig.tight_layout()
    out = Path(out_path)
    # the format savefig would infer from the name; written through mapopt.storage, so a
    # link planted at the file (or its temporary) is replaced, never written through
    fmt = out.suffix[1:].lower() or "png"
    supported = fig.canvas.get_supported_filetypes()
    if fmt not in supported:
        raise ValueError(
            f"out_path={str(out)!r} is invalid: must end in one of "
            f"{', '.join('.' + k for k in sorted(supported))}"
        )
    atomic_write(out, lambda f: fig.savefig(f, format=fmt, dpi=120), binary=True, root=root)
    return out


class _UsageError(Exception):
    pass


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # one line, exit 2, no usage dump
        raise _UsageError(message)


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m learned.plots``: bad input exits 2 with one line on stderr."""
    p = _Parser(
        prog="python -m learned.plots",
        description="Per-agent training reward and Gompertz delta vs runs (the paper's Fig. 3).",
    )
    p.add_argument("--da", help="metrics.csv of a DA-PPO run")
    p.add_argument("--sa", help="metrics.csv of an SA-PPO run")
    p.add_argument("--out", default="training_rewards.png", help="image file (PNG, PDF, SVG)")
    p.add_argument("--window", type=int, default=5, help="moving-average window in updates")
    try:
        args = p.parse_args(argv)
    except _UsageError as err:
        print(f"learned.plots: error: {err}", file=sys.stderr)
        return 2
    runs = {k: v for k, v in (("DA-PPO", args.da), ("SA-PPO", args.sa)) if v}
    try:
        if not runs:
            raise ValueError("give --da and/or --sa metrics files")
        validate("--window", args.window, Integer(1))
        from mapopt import ScenarioConfig
        from mapopt.env import gompertz_delta

        r = ScenarioConfig().reward
        ref = float(
            gompertz_delta(np.array(r.d0_m), r.d0_m, r.gompertz_drop, r.gompertz_slope_per_m)
        )
        out = plot_training_rewards(runs, args.out, window=args.window, d0_delta=ref)
    except (OSError, ValueError, KeyError) as err:
        print(f"learned.plots: error: {' '.join(str(err).split())}", file=sys.stderr)
        return 2
    print(out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
