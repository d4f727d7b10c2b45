"""The training log: ``metrics.csv`` (one row per update) and TensorBoard scalars."""

from __future__ import annotations

import csv
import io
import math
from pathlib import Path

from jcbf.common.files import atomic_write
from jcbf.runs.files import METRICS_FILE


class MetricsLog:
    """metrics.csv (one row per update) and TensorBoard scalars.

    On resume from update k, rows after k (written after the checkpoint that is being
    resumed) are dropped first, so the log matches the resumed run exactly.
    """

    def __init__(self, run_dir: Path, resume_from: int, write: bool = True):
        from tensorboardX import SummaryWriter

        self.path = run_dir / METRICS_FILE
        self.write = write
        self.rows: list[dict] = []
        if resume_from > 0 and self.path.exists():
            with self.path.open(newline="") as fh:
                self.rows = [r for r in csv.DictReader(fh) if int(r["update"]) <= resume_from]
        self.writer = None
        if write:
            self._rewrite()
            self.writer = SummaryWriter(str(run_dir / "tb"), purge_step=resume_from or None)

    def _rewrite(self):
        if not self.rows:
            atomic_write(self.path, lambda fh: None, "metrics log")
            return
        buf = io.StringIO()
        writer = csv.DictWriter(buf, fieldnames=list(self.rows[0]))
        writer.writeheader()
        writer.writerows(self.rows)
        atomic_write(self.path, lambda fh: fh.write(buf.getvalue().encode()), "metrics log")

    def append(self, row: dict):
        first = not self.rows
        self.rows.append(row)
        if not self.write:
            return
        if first:
            self._rewrite()
        else:
            with self.path.open("a", newline="") as fh:
                csv.DictWriter(fh, fieldnames=list(self.rows[0])).writerow(row)
        for key, value in row.items():
            if key != "update" and isinstance(value, float) and math.isfinite(value):
                self.writer.add_scalar(f"train/{key}", value, int(row["update"]))

    def close(self):
        if self.writer is not None:
            self.writer.flush()
            self.writer.close()
