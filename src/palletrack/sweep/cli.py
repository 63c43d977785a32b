"""``palletrack sweep`` and ``palletrack sweep-report``: argparse sub-commands.

Wired into ``palletrack``'s CLI with::

    from .sweep.cli import add_sweep_parsers
    add_sweep_parsers(sub)          # in build_parser(), sub = parser.add_subparsers(...)

Each handler parses, calls :func:`~palletrack.sweep.runner.run_sweep` or
:func:`~palletrack.sweep.report.write_report` and reports; expected failures (a bad spec, a
changed spec on --resume, a missing extra) leave as ``palletrack.cli.CommandError``: one line.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any, Mapping

from .outcomes import counts_text

__all__ = ["add_sweep_parsers", "cmd_sweep", "cmd_sweep_report"]

class _Bar:
    """A tqdm bar: runs done of the total, ETA, outcome counts so far."""

    def __init__(self) -> None:
        self.bar = None

    def start(self, total: int, done: int, counts: Mapping[str, int]) -> None:
        from tqdm import tqdm

        self.bar = tqdm(total=total, initial=done, unit="run", desc="sweep", dynamic_ncols=True)
        self.bar.set_postfix_str(counts_text(counts))

    def update(self, row: Mapping[str, Any], counts: Mapping[str, int]) -> None:
        self.bar.set_postfix_str(counts_text(counts), refresh=False)
        self.bar.update(1)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


def _command_error(exc: Exception):
    from ..cli import CommandError

    return CommandError(str(exc))


def cmd_sweep(args: argparse.Namespace) -> int:
    from .errors import SweepError
    from .runner import run_sweep

    progress = None if args.no_progress else _Bar()
    if progress is not None:
        try:
            import tqdm  # noqa: F401
        except ModuleNotFoundError:
            raise _command_error(SweepError("the progress bar needs tqdm: pip install 'palletrack[sim]' "
                                            "(or --no-progress)")) from None
    try:
        s = run_sweep(args.spec, out=args.out, n=args.n, workers=args.workers, backend=args.backend,
                      address=args.address, resume=args.resume, seed=args.seed, progress=progress,
                      retry_errors=args.retry_errors)
    except SweepError as exc:
        raise _command_error(exc) from exc
    print(f"sweep: {sum(s.counts.values())} of {s.planned} runs stored in {s.out} "
          f"({s.done_before} before, {s.ran} now, {s.wall_time_s / 60:.1f} min): {counts_text(s.counts)}")
    print(f"report: palletrack sweep-report {s.out}")
    return 0


def cmd_sweep_report(args: argparse.Namespace) -> int:
    from .errors import SweepError
    from .report import write_report

    try:
        paths = write_report(args.dir, plots=not args.no_plots)
    except SweepError as exc:
        raise _command_error(exc) from exc
    for p in paths:
        print(f"wrote {p}")
    return 0


def add_sweep_parsers(subparsers) -> None:
    """Register ``sweep`` and ``sweep-report`` on an argparse sub-parsers object."""
    p = subparsers.add_parser("sweep", help="many randomized runs on a local pool or Ray; results appended as JSON Lines")
    p.add_argument("spec", nargs="?", type=Path, default=None,
                   help="sweep spec YAML (default: the built-in configs/sweep.yaml)")
    p.add_argument("--n", type=int, default=None, help="runs 0..N-1 (default: the spec's runs)")
    p.add_argument("--workers", type=int, default=None, help="parallel runs (default: the cores, or the Ray CPUs)")
    p.add_argument("--backend", choices=["local", "ray"], default="local")
    p.add_argument("--address", default=None, help="Ray cluster address (default: start a local Ray instance)")
    p.add_argument("--out", type=Path, default=Path("out/sweep"))
    p.add_argument("--resume", action="store_true", help="continue the sweep in --out, skipping finished runs")
    p.add_argument("--retry-errors", action="store_true",
                   help="with --resume: run the runs stored as error again (their rows are set aside)")
    p.add_argument("--seed", type=int, default=None, help="replace the spec's seed")
    p.add_argument("--no-progress", action="store_true")
    p.set_defaults(func=cmd_sweep)

    p = subparsers.add_parser("sweep-report", help="Markdown summary and PNG plots of a sweep's results")
    p.add_argument("dir", type=Path, help="the sweep's output directory")
    p.add_argument("--no-plots", action="store_true", help="the Markdown only")
    p.set_defaults(func=cmd_sweep_report)
