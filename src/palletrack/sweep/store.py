"""The results of a sweep on disk: one JSON Lines file, appended as each run finishes.

Layout of the output directory::

    sweep.json    the spec's hash, seed, planned runs, the normalized spec (written first)
    spec.yaml     the spec as given
    runs.jsonl    one row per finished run (any order), appended and flushed per run
    errors-*.jsonl error rows set aside by ``--resume --retry-errors`` (their runs ran again)
    .lock         held while a sweep writes (a second sweep into the same directory stops)

Why JSON Lines and not Parquet: a row is one ``write`` of one line, flushed and fsynced, so
a sweep killed at any moment leaves every finished run on disk and at most one torn last
line, which :meth:`ResultsStore.open` cuts off before appending again. A Parquet file gets
its footer when it is closed: appending means a new file (row group) per run or rewriting
the file, and a kill mid-write loses the file. Rows also nest (overrides, events, the
drawn values) and a 500-run sweep is about a megabyte, read in well under a second.
"""

from __future__ import annotations

import json
import os
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

from .errors import SweepError
from .spec import SweepSpec

__all__ = ["ResultsStore", "read_rows", "read_meta", "ROWS_FILE", "META_FILE"]

ROWS_FILE = "runs.jsonl"
META_FILE = "sweep.json"
SPEC_FILE = "spec.yaml"
FORMAT = "palletrack-sweep/1"


def read_meta(out: Path) -> dict[str, Any]:
    path = Path(out) / META_FILE
    try:
        meta = json.loads(path.read_text())
    except FileNotFoundError:
        raise SweepError(f"{out}: no sweep here ({META_FILE} missing)") from None
    except json.JSONDecodeError as exc:
        raise SweepError(f"{path}: not valid JSON: {exc}") from None
    if meta.get("format") != FORMAT:
        raise SweepError(f"{path}: not a {FORMAT} file")
    return meta


def read_rows(out: Path) -> tuple[list[dict], int]:
    """The rows of ``out/runs.jsonl`` and the byte length of the good part.

    A last line without its newline is a run being written when the sweep was killed: it is
    left out (and cut off by :meth:`ResultsStore.open`). Any other bad line is an error.
    """
    path = Path(out) / ROWS_FILE
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        return [], 0
    rows, good, seen = [], 0, set()
    for n, line in enumerate(data.splitlines(keepends=True), start=1):
        if not line.endswith(b"\n"):
            break  # torn tail
        try:
            row = json.loads(line)
        except json.JSONDecodeError as exc:
            raise SweepError(f"{path}:{n}: not a JSON row ({exc})") from None
        if row["index"] in seen:
            raise SweepError(f"{path}:{n}: run {row['index']} stored twice")
        seen.add(row["index"])
        rows.append(row)
        good += len(line)
    return rows, good


class ResultsStore:
    def __init__(self, out: Path):
        self.out = Path(out)
        self._lock = None

    @property
    def rows_path(self) -> Path:
        return self.out / ROWS_FILE

    def open(self, spec: SweepSpec, runs: int, resume: bool, retry_errors: bool = False) -> list[dict]:
        """Start a sweep in ``out`` or, with ``resume``, continue the one there; return the
        rows already stored. Raises :class:`SweepError` for a directory holding another
        sweep, a changed spec on resume, or a sweep running there right now.

        ``retry_errors`` (with ``resume``): the rows with outcome ``error`` are moved from
        ``runs.jsonl`` to ``errors-<time>.jsonl``, so those runs are run again."""
        if retry_errors and not resume:
            raise SweepError("--retry-errors continues a sweep: it needs --resume")
        self.out.mkdir(parents=True, exist_ok=True)
        self._take_lock()
        meta_path = self.out / META_FILE
        if meta_path.exists():
            meta = read_meta(self.out)
            if not resume:
                raise SweepError(
                    f"{self.out} already holds a sweep (spec {meta['spec_hash']}, {meta['runs']} runs): "
                    "pass --resume to continue it, or another --out"
                )
            if meta["spec_hash"] != spec.hash:
                raise SweepError(
                    f"--resume: the spec differs from the one {self.out} was started with "
                    f"(hash {spec.hash} vs {meta['spec_hash']}, seed {spec.seed} vs {meta['seed']}): "
                    "resume with the same spec and seed, or start another --out"
                )
            meta["runs"] = max(int(meta["runs"]), runs)
        else:
            if self.rows_path.exists():
                raise SweepError(f"{self.rows_path} exists without {META_FILE}: not a sweep directory")
            meta = {
                "format": FORMAT,
                "spec_hash": spec.hash,
                "seed": spec.seed,
                "runs": runs,
                "spec_source": spec.source,
                "created": datetime.now(timezone.utc).isoformat(timespec="seconds"),
                "spec": dict(spec.normalized),
            }
            (self.out / SPEC_FILE).write_text(spec.text)
        _write_atomic(meta_path, json.dumps(meta, indent=2) + "\n")
        rows, good = read_rows(self.out)
        if self.rows_path.exists() and self.rows_path.stat().st_size != good:
            with open(self.rows_path, "r+b") as f:  # cut off the torn last line
                f.truncate(good)
        for row in rows:
            if row.get("spec_hash") != spec.hash:
                raise SweepError(f"{self.rows_path}: run {row['index']} has spec hash {row.get('spec_hash')}")
        if retry_errors:
            rows = self._set_aside_errors(rows)
        return rows

    def _set_aside_errors(self, rows: list[dict]) -> list[dict]:
        errors = [r for r in rows if r["outcome"] == "error"]
        if not errors:
            return rows
        keep = [r for r in rows if r["outcome"] != "error"]
        stamp = datetime.now(timezone.utc).strftime("%Y%m%dT%H%M%S")
        with open(self.out / f"errors-{stamp}.jsonl", "a", encoding="utf-8") as f:
            f.writelines(_line(r) for r in errors)
        _write_atomic(self.rows_path, "".join(_line(r) for r in keep))
        return keep

    def append(self, row: dict) -> None:
        line = _line(row)
        with open(self.rows_path, "a", encoding="utf-8") as f:
            f.write(line)
            f.flush()
            os.fsync(f.fileno())

    def _take_lock(self) -> None:
        try:
            import fcntl
        except ImportError:  # not POSIX: no protection against two sweeps in one directory
            return
        f = open(self.out / ".lock", "w")
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            f.close()
            raise SweepError(f"another sweep is writing to {self.out} right now") from None
        self._lock = f

    def close(self) -> None:
        if self._lock is not None:
            self._lock.close()
            self._lock = None


def _line(row: dict) -> str:
    return json.dumps(row, allow_nan=False, separators=(",", ":")) + "\n"


def _write_atomic(path: Path, text: str) -> None:
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(text)
    os.replace(tmp, path)
