"""Shared helpers of the benchmark scripts (not part of the pwmp package)."""

from __future__ import annotations

import json
import os
import platform
import sys
import time
from pathlib import Path

import matplotlib

matplotlib.use("Agg")

import numpy as np  # noqa: E402

HERE = Path(__file__).resolve().parent
REPO = HERE.parent
OUT = HERE / "out"
SCHUNK = REPO.parent / "shared" / "data" / "schunk_lwa4p.csv.gz"

if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))


def log(*args):
    print(*args, file=sys.stderr, flush=True)


def load_schunk(n_train: int = 20, n_test: int | None = None):
    """(train, test) recordings of the Schunk data, or None with a note if absent."""
    if not SCHUNK.exists():
        msg = f"note: {SCHUNK} not found; skipping the Schunk part"
        print(msg)
        log(msg)
        return None
    from pwmp.models.core.recording import load_recording

    rec = load_recording(SCHUNK)
    ids = rec.trajectory_ids()
    test_ids = ids[n_train:] if n_test is None else ids[n_train:n_train + n_test]
    return rec.select_trajectories(ids[:n_train]), rec.select_trajectories(test_ids)


def machine() -> dict:
    return {"python": platform.python_version(), "cpus": os.cpu_count(),
            "platform": platform.platform(), "numpy": np.__version__,
            "time": time.strftime("%Y-%m-%d %H:%M:%S")}


def save_json(name: str, data: dict) -> Path:
    OUT.mkdir(parents=True, exist_ok=True)
    path = OUT / name
    # imported here: agent_path_benchmark's --code picks the pwmp to import after _common
    from pwmp.models.core.plaindata import plain

    path.write_text(json.dumps(plain(data), indent=1))
    log(f"wrote {path}")
    return path


def m_q(e: np.ndarray, y: np.ndarray, q: float = 95.0) -> float:
    """Eq. (22): percentile(|e|, q) / median|y| over the finite rows of e."""
    e = np.asarray(e, dtype=float)
    ok = np.isfinite(e)
    if not ok.any():
        return float("nan")
    return float(np.percentile(np.abs(e[ok]), q)) / float(np.median(np.abs(y[ok])))


def table(headers, rows, fmt=None) -> str:
    """Plain-text table: right-aligned columns."""
    cells = [[str(h) for h in headers]]
    for r in rows:
        cells.append([(f"{v:.4g}" if isinstance(v, float) else str(v)) for v in r])
    w = [max(len(c[i]) for c in cells) for i in range(len(headers))]
    lines = [" ".join(c.rjust(w[i]) for i, c in enumerate(cells[0]))]
    lines.append("-" * len(lines[0]))
    lines += [" ".join(c.rjust(w[i]) for i, c in enumerate(r)) for r in cells[1:]]
    return "\n".join(lines)
