"""Text table of run records."""

from __future__ import annotations

from .records import RunRecord

__all__ = ["results_table"]


def _f(v, fmt: str) -> str:
    return "—" if v is None else format(v, fmt)


def results_table(records: list[RunRecord]) -> str:
    head = (
        f"{'scenario':<14} {'ctrl':<8} {'outcome':<10} {'drag mm':>8} {'fork tilt°':>10} "
        f"{'true rel°':>9} {'est rel°':>8} {'err RMS°':>8} {'track Hz':>8} {'ICP ms':>6} {'unload s':>8} {'lower':>6} {'align':>6} {'withdr':>6}"
    )
    lines = [head, "-" * len(head)]
    reasons = []
    for r in records:
        lines.append(
            f"{r.scenario:<14} {r.controller:<8} {r.outcome:<10} {_f(r.drag_mm, '8.1f')} "
            f"{_f(r.final_fork_tilt_deg, '10.2f')} {_f(r.final_true_relative_tilt_deg, '9.2f')} "
            f"{_f(r.final_estimated_relative_tilt_deg, '8.2f')} {_f(r.tilt_error_rms_deg, '8.3f')} "
            f"{_f(r.tracking_rate_hz, '8.1f')} {_f(r.tracker_latency_median_ms, '6.1f')} {_f(r.unload_time_s, '8.1f')} "
            f"{_f(r.phase_s.get('lowering'), '6.1f')} {_f(r.phase_s.get('aligning'), '6.1f')} "
            f"{_f(r.phase_s.get('withdrawing'), '6.1f')}"
        )
        if r.outcome_reason:
            reasons.append(f"  {r.scenario} ({r.controller}) {r.outcome}: {r.outcome_reason}")
    if reasons:
        lines += ["", "why not completed:"] + reasons
    fallbacks = sorted({r.camera_fallback_reason for r in records if r.camera_fallback_reason})
    if fallbacks:
        lines += ["", "camera: ray casting instead of the depth renderer:"] + [f"  {why}" for why in fallbacks]
    return "\n".join(lines)
