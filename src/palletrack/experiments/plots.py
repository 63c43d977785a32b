"""Plots in the style of the paper's figures (matplotlib, Agg backend)."""

from __future__ import annotations

import math
from pathlib import Path

from typing import TYPE_CHECKING

from .estimates import EstimateLog
from .records import DRAG_LIMIT_M, RunRecord

if TYPE_CHECKING:
    from ..sim import EpisodeLog

__all__ = ["plot_run", "plot_summary"]


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _switch_axis(ax, log: "EpisodeLog"):
    ax2 = ax.twinx()
    ax2.step(log.t, log.state_limit_switch.astype(float), "k--", where="post", lw=1.0, label="limit switch")
    ax2.set_ylim(-0.1, 1.6)
    ax2.set_yticks([0, 1])
    ax2.set_yticklabels(["off", "on"])
    return ax2


def _mark_withdrawal(ax, log: "EpisodeLog"):
    t_w = log.withdraw_start_s
    if t_w is not None:
        ax.axvline(t_w, color="0.6", lw=0.8)
        ax.text(t_w, ax.get_ylim()[1], " withdraw", va="top", fontsize=7, color="0.4")


def plot_run(log: "EpisodeLog", est: EstimateLog, record: RunRecord, path: Path, threshold_deg: float) -> Path:
    """Three stacked panels: relative tilt (estimated, true) with the limit switch dashed;
    measured fork tilt and its reference; pallet displacement on the surface."""
    plt = _plt()
    fig, axes = plt.subplots(3, 1, figsize=(7.5, 8.0), sharex=True)
    deg = 180.0 / math.pi
    ax = axes[0]
    ok = est.ok
    ax.plot(est.t[ok], est.relative_tilt[ok] * deg, ".", ms=3, label="estimated (ICP)")
    ax.plot(log.t, log.truth["relative_tilt"] * deg, "-", lw=1.0, alpha=0.8, label="true")
    ax.axhspan(-threshold_deg, threshold_deg, color="g", alpha=0.08, label=f"±{threshold_deg:g} deg")
    ax.set_ylabel("pallet − fork tilt [deg]")
    ax.legend(loc="upper left", fontsize=7)
    _switch_axis(ax, log)
    _mark_withdrawal(ax, log)
    ax = axes[1]
    ax.plot(log.t, log.state_tilt * deg, label="measured fork tilt")
    ax.plot(log.t, log.cmd_tilt_reference * deg, "--", lw=1.0, label="tilt reference")
    ax.plot(log.t, log.truth["surface_pitch"] * deg, ":", lw=1.0, label="surface pitch (true)")
    ax.set_ylabel("tilt [deg]  (+ = tips down)")
    ax.legend(loc="best", fontsize=7)
    _mark_withdrawal(ax, log)
    ax = axes[2]
    ax.plot(log.t, log.truth["pallet_displacement"] * 1000.0, label="pallet displacement on surface")
    ax.axhline(DRAG_LIMIT_M * 1000.0, color="r", lw=0.8, ls="--", label=f"drag limit {DRAG_LIMIT_M * 1000.0:g} mm")
    ax.set_ylabel("displacement [mm]")
    ax.set_xlabel("time [s]")
    ax.legend(loc="upper left", fontsize=7)
    _mark_withdrawal(ax, log)
    reason = f" — {record.halt_reason}" if record.halt_reason else ""
    fig.suptitle(f"{record.scenario} ({record.controller}): {record.outcome}{reason}"[:120], fontsize=9)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_summary(runs: list[tuple["EpisodeLog", EstimateLog, RunRecord]], path: Path, title: str) -> Path:
    """The paper's Fig. 8/9 layout: estimated relative tilt and measured fork tilt, all runs."""
    plt = _plt()
    fig, axes = plt.subplots(2, 1, figsize=(7.5, 6.0), sharex=True)
    deg = 180.0 / math.pi
    for log, est, rec in runs:
        ok = est.ok
        label = f"{rec.scenario} ({rec.controller})"
        (line,) = axes[0].plot(est.t[ok], est.relative_tilt[ok] * deg, lw=1.0, label=label)
        axes[0].step(log.t, 0.5 * log.state_limit_switch.astype(float) - 4.5, "--", color=line.get_color(), lw=0.8,
                     where="post")
        axes[1].plot(log.t, log.state_tilt * deg, lw=1.0, color=line.get_color(), label=label)
    axes[0].set_ylabel("estimated pallet − fork [deg]")
    axes[0].text(0.01, 0.02, "dashed: limit switch (high = on)", transform=axes[0].transAxes, fontsize=7)
    axes[1].set_ylabel("measured fork tilt [deg]")
    axes[1].set_xlabel("time [s]")
    axes[0].legend(fontsize=7, loc="upper right")
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


