"""The history on disk: SQLite in WAL mode, one row per body, kind and commit, its arrays as blobs.

A row ("chunk") holds a body's rows of one kind (raw poses, or the estimates of a
mode) for one commit, with a CRC of its bytes. The writer commits at least every
0.25 s from its own thread, so a SIGKILL loses at most the last fraction of a
second; a SIGTERM drains everything first. WAL with synchronous=NORMAL: a commit
survives the process dying; on power loss the last commits may roll back, and the
file stays consistent. A damaged file is moved aside at start, and the chunks it
still yields are copied into a new one: the service always starts.
"""

from __future__ import annotations

import fcntl
import sqlite3
import time
import urllib.parse
import zlib
from pathlib import Path

import numpy as np

SCHEMA = 1
_SCHEMA_SQL = """
CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS chunks (
    id INTEGER PRIMARY KEY,
    kind TEXT NOT NULL,      -- 'pose', or the estimator mode of estimates
    body TEXT NOT NULL,
    ns INTEGER NOT NULL,     -- 1: keys are int64 ns; 0: float64 s
    t_first REAL NOT NULL,   -- seconds, for retention
    t_last REAL NOT NULL,
    n INTEGER NOT NULL,
    width INTEGER NOT NULL,
    keys BLOB NOT NULL,      -- n little-endian keys
    rows BLOB NOT NULL,      -- n x width little-endian float64
    crc INTEGER NOT NULL     -- zlib.crc32 of kind NUL body, then keys, then rows
);
CREATE INDEX IF NOT EXISTS chunks_by_body ON chunks (kind, body, t_last);
"""
_COLUMNS = "kind, body, ns, t_first, t_last, n, width, keys, rows, crc"


class DiskHistory:
    """One SQLite file of chunks. open() never raises: what went wrong is in `problem`, and the store is then off."""

    def __init__(self, path: Path, duration: float, max_samples: int, max_bytes: int):
        self.path = Path(path)
        self.duration, self.max_samples, self.max_bytes = duration, int(max_samples), int(max_bytes)
        self.db: sqlite3.Connection | None = None
        self.problem: str | None = None  # why the store is off, or what was found wrong at start
        self.recovered = 0  # chunks copied out of a damaged file
        self._lock_file = None

    # -- opening ------------------------------------------------------------------------
    def open(self, lock_wait: float = 3.0) -> bool:
        """Opens (or creates) the file; True if the history is durable from now on. Waits up to lock_wait seconds
        for the lock: the writer of a service that just died finishes its last commit."""
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._lock_file = open(self.path.with_name(self.path.name + ".lock"), "w")
            deadline = time.monotonic() + lock_wait
            while True:
                try:
                    fcntl.flock(self._lock_file, fcntl.LOCK_EX | fcntl.LOCK_NB)
                    break
                except BlockingIOError:
                    if time.monotonic() > deadline:
                        raise
                    time.sleep(0.05)
        except BlockingIOError:
            self.problem = f"{self.path} is in use by another posedot; this one keeps its history in memory only"
            return False
        except OSError as exc:
            self.problem = f"cannot use {self.path.parent}: {exc.strerror or exc}; the history is kept in memory only"
            return False
        try:
            damage = self._damage()
            if damage is not None:
                self._set_aside(damage)
            self.db = self._connect(self.path)
        except (sqlite3.Error, OSError) as exc:
            self.problem = f"cannot open {self.path}: {exc}; the history is kept in memory only"
            self.db = None
            return False
        return True

    def attach(self) -> bool:
        """Connects to a file that open() (in the service's process) has locked and checked: the writer's side."""
        try:
            self.db = self._connect(self.path)
        except sqlite3.Error as exc:
            self.problem = f"cannot open {self.path}: {exc}; the history is kept in memory only"
            return False
        return True

    def lock_fd(self) -> int:
        """The lock file's descriptor, for the writer process to hold the lock as long as it writes."""
        return self._lock_file.fileno()

    @staticmethod
    def _connect(path: Path) -> sqlite3.Connection:
        db = sqlite3.connect(path, check_same_thread=False, isolation_level=None)
        db.execute("PRAGMA page_size = 65536")  # before the first table: a chunk spans few overflow pages
        db.execute("PRAGMA auto_vacuum = INCREMENTAL")  # also before it: freed pages can go back to the file system
        db.execute("PRAGMA journal_mode = WAL")
        db.execute("PRAGMA synchronous = NORMAL")
        db.executescript(_SCHEMA_SQL)
        db.execute("INSERT OR IGNORE INTO meta VALUES ('schema', ?)", (str(SCHEMA),))
        return db

    def _damage(self) -> str | None:
        """What is wrong with an existing file (None: nothing, or no file)."""
        if not self.path.exists():
            return None
        try:
            db = sqlite3.connect(self.path)  # read-write: after a SIGKILL, reading needs the log recovered
            try:
                result = [r[0] for r in db.execute("PRAGMA quick_check")]
                if result != ["ok"]:
                    return "; ".join(result[:3])
                schema = db.execute("SELECT value FROM meta WHERE key = 'schema'").fetchone()
                if schema is None or schema[0] != str(SCHEMA):
                    return f"schema {schema[0] if schema else 'unknown'}, not {SCHEMA}"
            finally:
                db.close()
        except sqlite3.Error as exc:
            return str(exc)
        return None

    def _set_aside(self, damage: str) -> None:
        """Moves a damaged file aside and copies what it still yields into a new one."""
        aside = self.path.with_name(f"{self.path.name}.damaged-{time.strftime('%Y%m%dT%H%M%S')}")
        for suffix in ("", "-wal", "-shm"):
            src = Path(str(self.path) + suffix)
            if src.exists():
                src.rename(Path(str(aside) + suffix))
        found = 0
        try:
            fresh = self._connect(self.path)
            old = sqlite3.connect(f"file:{urllib.parse.quote(str(aside))}?mode=ro", uri=True)
            try:
                ids = [r[0] for r in old.execute("SELECT id FROM chunks ORDER BY id")]
            except sqlite3.Error:
                ids = []
            found = len(ids)
            for chunk_id in ids:
                try:
                    row = old.execute(f"SELECT {_COLUMNS} FROM chunks WHERE id = ?", (chunk_id,)).fetchone()
                except sqlite3.Error:
                    continue
                if row is not None and _intact(row):
                    fresh.execute(f"INSERT INTO chunks ({_COLUMNS}) VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?)", row)
                    self.recovered += 1
            old.close()
            fresh.close()
        except sqlite3.Error:
            pass
        self.problem = (f"{self.path.name} was damaged ({damage}): {self.recovered} of {found} chunks recovered; "
                        f"the damaged file is kept as {aside.name}")

    # -- reading back -------------------------------------------------------------------
    def load(self):
        """Yields (kind, body, ns, keys, rows) per kind and body, in time order; damaged chunks are skipped (counted in
        `skipped`). Where a body's time went back (its stream restarted), only the newest timeline is kept."""
        self.skipped = 0
        if self.db is None:
            return
        db = self.db
        db.text_factory = lambda b: b.decode("utf-8", "surrogateescape")  # a damaged name fails its CRC, not the read
        groups: dict = {}
        try:  # the table's own rows, not an index: quick_check passes some damaged indexes, which mislabel or fail
            for chunk_id, kind, body in db.execute("SELECT id, kind, body FROM chunks NOT INDEXED"):
                groups.setdefault((kind, body), []).append(chunk_id)
        except sqlite3.Error:  # damaged pages past what quick_check saw: what was read before them comes back
            self.skipped += 1
        for (kind, body), ids in groups.items():
            parts, last = [], None
            for chunk_id in sorted(ids):
                try:  # one row at a time: a damaged one costs itself
                    row = db.execute(f"SELECT {_COLUMNS} FROM chunks WHERE id = ?", (chunk_id,)).fetchone()
                except sqlite3.Error:
                    row = None
                if row is None or not _intact(row) or (row[0], row[1]) != (kind, body):
                    self.skipped += 1
                    continue
                ns, keys, rows = _arrays(row)
                if last is not None and (keys[0] <= last or ns != parts[-1][0]):
                    parts = []  # a new timeline
                parts.append((ns, keys, rows))
                last = keys[-1]
            if parts:
                yield kind, body, parts[-1][0], np.concatenate([p[1] for p in parts]), np.concatenate([p[2] for p in parts])

    # -- writing ------------------------------------------------------------------------
    def write(self, chunks: list) -> int:
        """(kind, body, keys, rows) in one transaction; returns the bytes written."""
        records, size = [], 0
        for kind, body, keys, rows in chunks:
            ns = keys.dtype.kind == "i"
            kb = memoryview(np.ascontiguousarray(keys, "<i8" if ns else "<f8")).cast("B")  # no copy where already so
            rb = memoryview(np.ascontiguousarray(rows, "<f8")).cast("B")
            scale = 1e-9 if ns else 1.0
            crc = _crc(kind, body, kb, rb)
            records.append((kind, body, int(ns), float(keys[0]) * scale, float(keys[-1]) * scale, len(keys), rows.shape[1], kb, rb, crc))
            size += len(kb) + len(rb)
        with self.db:
            self.db.execute("BEGIN")
            self.db.executemany(f"INSERT INTO chunks ({_COLUMNS}) VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?)", records)
        return size

    def meta(self, key: str) -> str | None:
        row = self.db.execute("SELECT value FROM meta WHERE key = ?", (key,)).fetchone()
        return None if row is None else row[0]

    def set_meta(self, key: str, value: str) -> None:
        self.db.execute("INSERT OR REPLACE INTO meta VALUES (?, ?)", (key, value))

    def forget_kinds(self, keep: tuple) -> int:
        """Deletes the chunks of every kind but keep's; returns the rows they held."""
        marks = ", ".join("?" * len(keep))
        n = self.db.execute(f"SELECT COALESCE(SUM(n), 0) FROM chunks WHERE kind NOT IN ({marks})", keep).fetchone()[0]
        self.db.execute(f"DELETE FROM chunks WHERE kind NOT IN ({marks})", keep)
        return int(n)

    def forget(self, body: str, kind: str | None = None) -> None:
        """Deletes a body's chunks (of one kind, or all)."""
        if kind is None:
            self.db.execute("DELETE FROM chunks WHERE body = ?", (body,))
        else:
            self.db.execute("DELETE FROM chunks WHERE body = ? AND kind = ?", (body, kind))

    def trim(self) -> None:
        """Retention on disk: duration and max_samples per kind and body (whole chunks), then max_bytes over all."""
        db = self.db
        db.execute("DELETE FROM chunks WHERE t_last < (SELECT MAX(c.t_last) FROM chunks c WHERE c.kind = chunks.kind "
                   "AND c.body = chunks.body) - ?", (self.duration,))
        db.execute("DELETE FROM chunks WHERE id IN (SELECT id FROM (SELECT id, SUM(n) OVER (PARTITION BY kind, body "
                   "ORDER BY id DESC ROWS BETWEEN UNBOUNDED PRECEDING AND 1 PRECEDING) AS newer FROM chunks) "
                   "WHERE newer >= ?)", (self.max_samples,))
        while self.max_bytes and self.used_bytes() > self.max_bytes:
            oldest = db.execute("SELECT id FROM chunks ORDER BY t_last, id LIMIT 16").fetchall()
            if not oldest:
                break
            db.executemany("DELETE FROM chunks WHERE id = ?", oldest)
        db.execute("PRAGMA incremental_vacuum")

    # -- reporting ----------------------------------------------------------------------
    def used_bytes(self) -> int:
        """Bytes of the chunks' pages (the file less its free pages)."""
        pages = self.db.execute("PRAGMA page_count").fetchone()[0] - self.db.execute("PRAGMA freelist_count").fetchone()[0]
        return pages * self.db.execute("PRAGMA page_size").fetchone()[0]

    def file_bytes(self) -> int:
        """The file and its write-ahead log on disk."""
        return sum(p.stat().st_size for p in (self.path, Path(str(self.path) + "-wal")) if p.exists())

    def close(self) -> None:
        db, self.db = self.db, None  # first: a history still being read back stops at its next chunk
        if db is not None:
            try:
                db.execute("PRAGMA wal_checkpoint(TRUNCATE)")
            finally:
                db.close()
        if self._lock_file is not None:
            self._lock_file.close()
            self._lock_file = None


def _crc(kind: str, body: str, kb, rb) -> int:
    return zlib.crc32(rb, zlib.crc32(kb, zlib.crc32(f"{kind}\0{body}".encode("utf-8", "surrogatepass"))))


def _intact(row) -> bool:
    """The chunk's fields have their types, its sizes agree and its CRC matches."""
    kind, body, ns, _, _, n, width, kb, rb, crc = row
    return (isinstance(kind, str) and isinstance(body, str) and isinstance(kb, bytes) and isinstance(rb, bytes)
            and isinstance(n, int) and isinstance(width, int) and n > 0 and width > 0
            and len(kb) == 8 * n and len(rb) == 8 * n * width and _crc(kind, body, kb, rb) == crc)


def _arrays(row):
    ns, n, width, kb, rb = bool(row[2]), row[5], row[6], row[7], row[8]
    keys = np.frombuffer(kb, "<i8" if ns else "<f8").astype(np.int64 if ns else np.float64)
    return ns, keys, np.frombuffer(rb, "<f8").reshape(n, width).astype(np.float64)
