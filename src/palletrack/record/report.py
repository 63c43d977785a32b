"""What a replay found: every update (recorded, replayed, truth), a table and a plot."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

__all__ = ["ReplayRow", "ReplayReport"]

_NAN = math.nan


@dataclass
class ReplayRow:
    """One tracker update: the recorded and the replayed estimate, the truth at the frame,
    and the fork state the replay gave the tracker. NaN/False where a bag has no such data
    (a foreign bag has no recorded estimates and no truth)."""

    stamp: float
    replayed_valid: bool
    replayed_relative_tilt: float
    replayed_height_offset: float
    replayed_reason: str | None
    recorded_valid: bool = False
    recorded_relative_tilt: float = _NAN
    recorded_height_offset: float = _NAN
    true_relative_tilt: float = _NAN
    true_height_offset: float = _NAN
    state_tilt: float = _NAN
    state_fork_height: float = _NAN
    state_reach: float = _NAN


@dataclass
class ReplayReport:
    source: str
    overrides: list[str]
    starts: int
    mode: str = "recorded calls"  # or "frames" (every frame, states interpolated at its stamp)
    rows: list[ReplayRow] = field(default_factory=list)
    start_errors: list[str] = field(default_factory=list)
    skipped: list[str] = field(default_factory=list)  # frames not tracked, and why

    def _errors(self, which: str, quantity: str) -> np.ndarray:
        return np.array([getattr(r, f"{which}_{quantity}") - getattr(r, f"true_{quantity}") for r in self.rows
                         if getattr(r, f"{which}_valid") and math.isfinite(getattr(r, f"true_{quantity}"))])

    def errors(self, which: str) -> dict:
        """Error of ``which`` ("recorded" | "replayed") against the truth: RMS and largest
        relative tilt (deg), RMS height offset (mm); None without truth."""
        tilt, height = self._errors(which, "relative_tilt"), self._errors(which, "height_offset")
        rms = lambda e, k: float(k * math.sqrt(np.mean(np.square(e)))) if e.size else None  # noqa: E731
        return {"n": int(tilt.size), "tilt_rms_deg": rms(tilt, 180.0 / math.pi),
                "tilt_max_deg": float(np.degrees(np.max(np.abs(tilt)))) if tilt.size else None,
                "height_rms_mm": rms(height, 1e3)}

    def summary(self) -> dict:
        both = [r for r in self.rows if r.recorded_valid and r.replayed_valid]
        d_tilt = [abs(r.replayed_relative_tilt - r.recorded_relative_tilt) for r in both]
        d_h = [abs(r.replayed_height_offset - r.recorded_height_offset) for r in both]
        rec, rep = self.errors("recorded"), self.errors("replayed")
        has_recorded = any(math.isfinite(r.recorded_relative_tilt) for r in self.rows)
        return {
            "source": self.source,
            "mode": self.mode,
            "overrides": self.overrides,
            "starts": self.starts,
            "start_errors": self.start_errors,
            "updates": len(self.rows),
            "skipped_frames": len(self.skipped),
            "valid_recorded": sum(r.recorded_valid for r in self.rows),
            "valid_replayed": sum(r.replayed_valid for r in self.rows),
            "validity_differs": sum(r.recorded_valid != r.replayed_valid for r in self.rows) if has_recorded else None,
            "identical": (has_recorded and all(r.recorded_valid == r.replayed_valid for r in self.rows)
                          and all(a == 0.0 for a in d_tilt + d_h)),
            "max_abs_diff_relative_tilt_deg": math.degrees(max(d_tilt)) if d_tilt else None,
            "max_abs_diff_height_offset_m": max(d_h) if d_h else None,
            "error_rms_recorded_deg": rec["tilt_rms_deg"],
            "error_rms_replayed_deg": rep["tilt_rms_deg"],
            "error_recorded": rec,
            "error_replayed": rep,
        }

    def table(self) -> str:
        s = self.summary()
        fmt = lambda v, p=4: "—" if v is None else f"{v:.{p}f}"  # noqa: E731
        head = f"replay of {s['source']} ({s['mode']})" + (f" with {' '.join(s['overrides'])}" if s["overrides"] else "")
        lines = [head, f"{'':<10}{'valid':>7}{'vs truth: n':>13}{'tilt RMS°':>11}{'tilt max°':>11}{'height RMS mm':>15}"]
        for which in ("recorded", "replayed"):
            e = s[f"error_{which}"]
            lines.append(f"{which:<10}{s[f'valid_{which}']:>7}{e['n']:>13}{fmt(e['tilt_rms_deg']):>11}"
                         f"{fmt(e['tilt_max_deg']):>11}{fmt(e['height_rms_mm'], 2):>15}")
        tail = f"{s['updates']} updates, {s['starts']} start(s)"
        if s["skipped_frames"]:
            tail += f", {s['skipped_frames']} frame(s) not tracked (first: {self.skipped[0]})"
        if s["validity_differs"] is not None:
            tail += (f"; validity differs on {s['validity_differs']}; largest difference "
                     f"{fmt(s['max_abs_diff_relative_tilt_deg'], 6)} deg relative tilt, "
                     f"{fmt(s['max_abs_diff_height_offset_m'], 6)} m height offset; identical: {s['identical']}")
        lines.append(tail)
        return "\n".join(lines)

    def plot(self, path: Path) -> Path | None:
        """Relative tilt over the run (truth, recorded, replayed) and the errors; None
        without matplotlib (the ``plots`` extra) or without updates."""
        try:
            import matplotlib
        except ImportError:
            return None
        if not self.rows:
            return None
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        t = np.array([r.stamp for r in self.rows])
        col = lambda name, valid=None: np.array([getattr(r, name) if (valid is None or getattr(r, valid)) else np.nan  # noqa: E731
                                                 for r in self.rows], dtype=float)
        true = np.degrees(col("true_relative_tilt"))
        rec = np.degrees(col("recorded_relative_tilt", "recorded_valid"))
        rep = np.degrees(col("replayed_relative_tilt", "replayed_valid"))
        fig, axes = plt.subplots(2, 1, figsize=(8, 5.5), sharex=True)
        ax = axes[0]
        if np.isfinite(true).any():
            ax.plot(t, true, "k-", lw=1.2, label="true")
        if np.isfinite(rec).any():
            ax.plot(t, rec, "o-", ms=3, lw=0.8, label="recorded")
        ax.plot(t, rep, "x--", ms=4, lw=0.8, label="replayed" + (f" ({' '.join(self.overrides)})" if self.overrides else ""))
        ax.set_ylabel("relative tilt (deg)")
        ax.legend(fontsize=8)
        ax.set_title(f"replay of {Path(self.source).name}", fontsize=9)
        ax = axes[1]
        if np.isfinite(true).any():
            if np.isfinite(rec).any():
                ax.plot(t, rec - true, "o-", ms=3, lw=0.8, label="recorded - true")
            ax.plot(t, rep - true, "x--", ms=4, lw=0.8, label="replayed - true")
            ax.set_ylabel("error (deg)")
        else:  # no truth (a foreign bag): the difference to the recorded estimates, if any
            ax.plot(t, rep - rec, "x--", ms=4, lw=0.8, label="replayed - recorded")
            ax.set_ylabel("difference (deg)")
        ax.axhline(0.0, color="0.6", lw=0.6)
        ax.legend(fontsize=8)
        ax.set_xlabel("frame stamp (s)")
        fig.tight_layout()
        fig.savefig(path, dpi=110)
        plt.close(fig)
        return path
