"""`posedot bench store`: the durable history's write path alone, against the alternatives considered.

Each commit holds 0.25 s of poses of every body, with their states (one mode: each
state's time and seq, restore.py re-estimates the rest), as the service's disk writer writes them. Compared, on the same rows:
- posedot's SQLite store: a row per body, kind and commit, arrays as blobs (disk.DiskHistory);
- SQLite with a row per pose, the schema one would write first;
- an append-only binary file per kind, written and flushed, with no index, no
  retention and no crash check: the floor of what any store could cost.
"""

from __future__ import annotations

import json
import sqlite3
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np

from .disk import DiskHistory
from .store import POSE_WIDTH


def _commits(bodies: int, rate: float, seconds: float):
    """[(kind, body, keys, rows)] per 0.25 s commit."""
    per = int(rate * 0.25)
    rng = np.random.default_rng(0)
    pose_rows, est_rows = rng.standard_normal((per, POSE_WIDTH)), np.arange(per, dtype=np.float64)[:, None]  # seq
    out = []
    for c in range(int(seconds / 0.25)):
        keys = 1_700_000_000.0 + c * 0.25 + np.arange(per) / rate
        out.append([(kind, f"body{b}", keys, rows) for b in range(bodies) for kind, rows in (("pose", pose_rows), ("causal", est_rows))])
    return out


def _ours(path: Path, commits) -> float:
    disk = DiskHistory(path, 1e9, 10**12, 1 << 40)
    disk.open()
    t0 = time.perf_counter()
    for chunks in commits:
        disk.write(chunks)
    disk.close()  # the final checkpoint counts: it is part of the cost
    return time.perf_counter() - t0


def _row_per_pose(path: Path, commits) -> float:
    db = sqlite3.connect(path, isolation_level=None)
    db.execute("PRAGMA journal_mode = WAL")
    db.execute("PRAGMA synchronous = NORMAL")
    db.execute("CREATE TABLE rows (kind TEXT, body TEXT, t REAL, v BLOB)")
    db.execute("CREATE INDEX by_body ON rows (kind, body, t)")
    t0 = time.perf_counter()
    for chunks in commits:
        db.execute("BEGIN")
        db.executemany("INSERT INTO rows VALUES (?, ?, ?, ?)",
                       ((kind, body, float(k), r.tobytes()) for kind, body, keys, rows in chunks for k, r in zip(keys, rows)))
        db.execute("COMMIT")
    db.execute("PRAGMA wal_checkpoint(TRUNCATE)")
    db.close()
    return time.perf_counter() - t0


def _flat_files(path: Path, commits) -> float:
    path.mkdir()
    files = {kind: open(path / f"{kind}.bin", "ab") for kind in ("pose", "causal")}
    t0 = time.perf_counter()
    for chunks in commits:
        for kind, _body, keys, rows in chunks:
            files[kind].write(keys.tobytes())
            files[kind].write(rows.tobytes())
        for fh in files.values():
            fh.flush()
    for fh in files.values():
        fh.close()
    return time.perf_counter() - t0


def _size(path: Path) -> int:
    if path.is_dir():
        return sum(p.stat().st_size for p in path.iterdir())
    return sum(p.stat().st_size for p in path.parent.glob(path.name + "*") if not p.name.endswith(".lock"))


def main(args) -> int:
    repeat = max(1, args.repeat)
    bodies, rate, seconds = (10, 1000.0, 2.0) if args.quick else (100, 1000.0, 5.0)
    commits = _commits(bodies, rate, seconds)
    poses = bodies * rate * seconds
    stores = {"posedot (SQLite, a row per body and commit)": _ours, "SQLite, a row per pose": _row_per_pose,
              "append-only flat files (floor)": _flat_files}
    times: dict = {name: [] for name in stores}
    sizes: dict = {}
    for _ in range(repeat):  # interleaved
        for name, write in stores.items():
            with tempfile.TemporaryDirectory() as tmp:
                path = Path(tmp) / "store"
                times[name].append(write(path if "flat" in name else path.with_suffix(".sqlite3"), commits))
                sizes[name] = _size(path if "flat" in name else path.with_suffix(".sqlite3"))
    result = {}
    print(f"store writes: {bodies} bodies at {rate:g} Hz for {seconds:g} s ({poses:.0f} poses, each with its state's time and seq), "
          f"a commit every 0.25 s; median of {repeat}:")
    for name in stores:
        s = statistics.median(times[name])
        result[name] = {"seconds": s, "poses_per_s": poses / s, "bytes_per_pose": sizes[name] / poses}
        print(f"  {name}: {poses / s:,.0f} poses/s, {sizes[name] / poses:.0f} bytes a pose on disk")
    us = _restore_cost(repeat, 50_000 if args.quick else 1_000_000)
    result["restore_us_per_pose"] = us
    print(f"  restore at start, the states re-estimated from the poses: {us:.2f} µs a pose (one body, causal, window 0.1 s)")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(result, fh, indent=2)
    return 0


def _restore_cost(repeat: int, n: int) -> float:
    """µs a pose of restore.reestimated (what a start costs per pose kept), median of repeat."""
    from posedot.synthetic import truth

    from .config import EstimatorSettings
    from .restore import reestimated

    settings = EstimatorSettings(modes=["causal"])
    t = 1.7e9 + np.arange(n) / 200.0
    tr = truth(t - t[0])
    rows = np.concatenate([tr["p"], tr["q"], np.ones((n, 1))], axis=1)
    reestimated(settings, "causal", False, t[:2000], rows[:2000], t[:1], t[:2000], np.arange(2000.0))  # compiled first
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        reestimated(settings, "causal", False, t, rows, t[:1], t, np.arange(float(n)))
        times.append(time.perf_counter() - t0)
    return statistics.median(times) / n * 1e6
