"""The durable history's writer in a process of its own (disk_child), so that no disk work holds the service's GIL
or its CPU: the service's side, its supervision, and the read-back at start.

The service sends each fold's arrays down a pipe as they are, one writev per fold, with the GIL
released; the writer runs at the lowest CPU priority and reports its figures back as JSON lines.
A writer that dies is started again; the rows it had not reported written are counted as lost.
"""

from __future__ import annotations

import json
import logging
import os
import re
import select
import subprocess
import sys
import threading
import time
from pathlib import Path

from .disk import DiskHistory
from .disk_child import COUNTED, encode
from .disk_writer import Pending, fold_rows

log = logging.getLogger("posedot.service")
SEND_EVERY = 0.1  # seconds between sends: with the writer's commit interval, what a SIGKILL can cost at most
_RESTART_AFTER = 5.0  # seconds before a writer that died is started again
_SUMMED = ("written_bytes", "written_rows", "commits")
_STUCK_AFTER = 30.0  # seconds a writer may take nothing from the pipe before it counts as dead (a hung disk)


def open_durable(settings, counters):
    """(DiskProcess, DiskHistory) for [history] dir, (None, DiskHistory) where it cannot be used, or (None, None)
    for memory only: never raises, so the service always starts."""
    h = settings.history
    if not h.dir:
        return None, None
    prefix = re.sub(r"[^A-Za-z0-9._-]", "_", settings.output.prefix)
    disk = DiskHistory(Path(h.dir).expanduser() / f"{prefix}.sqlite3", h.duration, h.max_samples, h.max_bytes)
    if not disk.open():
        log.warning("%s", disk.problem)
        return None, disk
    if disk.problem:
        log.warning("%s", disk.problem)
    return DiskProcess(disk, max(64 << 20, settings.queue.max_bytes), counters), disk


class DiskProcess(Pending):
    """The service's side: folds queued (bounded), sent every SEND_EVERY to the writer process, which it supervises."""

    def __init__(self, disk: DiskHistory, max_pending: int, counters):
        super().__init__(max_pending, counters)
        self.disk = disk  # opened here (lock, damage check, read-back); the writer process writes it
        self._child: subprocess.Popen | None = None
        self._reports: threading.Thread | None = None  # reads the running writer's reports
        self._sent_rows = self._written_rows = 0  # rows sent to the running writer, and reported written by it
        self._not_before = 0.0  # a writer that died is started again from then on
        self._beat = lambda: None  # the watchdog's, while a send waits for the pipe

    def run(self, running: threading.Event, beat) -> None:
        """Sends what is pending every SEND_EVERY until running is cleared, then once more. While a writer that died
        waits to be started again, the folds wait too (bounded by max_pending)."""
        self._beat = beat
        while True:
            beat()
            stopping = not running.is_set()
            if not stopping:
                time.sleep(SEND_EVERY)
            self._reap()  # a writer that died is counted now, not at the next fold
            if stopping or self._writer_alive() or time.monotonic() >= self._not_before:
                self._send(self.take())
            if stopping:
                return

    def finish(self) -> None:
        """Sends what is left, closes the pipe and waits for the writer to commit it: a SIGTERM loses nothing."""
        self._send(self.take())
        child, self._child = self._child, None
        if child is not None:
            try:
                child.stdin.close()
                child.wait(timeout=120)
            except (OSError, subprocess.TimeoutExpired) as exc:
                self.counters["history_disk_errors"] += 1
                log.warning("the history writer did not finish: %s; stopping it", exc)
                child.kill()
            self._reports.join(timeout=5)
            self._count_lost()
        try:
            self.disk.close()
        except Exception as exc:  # noqa: BLE001 - a stop must complete
            log.warning("history file not closed cleanly: %s: %s", type(exc).__name__, exc)

    def _send(self, items: list) -> None:
        if not items:
            return
        sent = 0
        try:
            child = self._writer()
            for item in items:
                self._write_all(child, encode(item))
                sent += 1
                self._sent_rows += fold_rows([item])
        except (OSError, ValueError) as exc:  # a writer that died, hung or could not start
            self.counters["history_disk_errors"] += 1
            self.counters["history_disk_dropped_rows"] += fold_rows(items[sent:])
            log.warning("history not written to disk: %s: %s", type(exc).__name__, exc)
            self._stop_writer()

    def _write_all(self, child: subprocess.Popen, buffers: list) -> None:
        """All of buffers into the writer's pipe (the GIL released while the kernel copies). While the pipe is full
        it beats the watchdog; a writer that exits, or takes nothing for _STUCK_AFTER seconds, raises OSError."""
        fd = child.stdin.fileno()
        views = [memoryview(b).cast("B") for b in buffers]
        progress = time.monotonic()
        while views:
            try:
                n = os.writev(fd, views)
            except BlockingIOError:
                select.select([], [fd], [], 0.2)
                self._beat()
                if child.poll() is not None:
                    raise BrokenPipeError(f"the history writer exited ({child.returncode})") from None
                if time.monotonic() - progress > _STUCK_AFTER:
                    raise TimeoutError(f"the history writer took nothing for {_STUCK_AFTER:g} s") from None
                continue
            progress = time.monotonic()
            while views and n >= len(views[0]):
                n -= len(views[0])
                views.pop(0)
            if views and n:
                views[0] = views[0][n:]

    def _writer_alive(self) -> bool:
        return self._child is not None and self._child.poll() is None

    def _writer(self) -> subprocess.Popen:
        """The writer process, started (again) if need be."""
        self._reap()
        if self._child is not None:
            return self._child
        d = self.disk
        self._not_before = time.monotonic() + _RESTART_AFTER  # one that dies at once is not started in a loop
        child = subprocess.Popen(
            [sys.executable, "-m", "posedot_service.disk_child", str(d.path), repr(d.duration), str(d.max_samples), str(d.max_bytes)],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, pass_fds=(d.lock_fd(),), env={**os.environ, "PYTHONPATH": _path()},
        )
        os.set_blocking(child.stdin.fileno(), False)  # a full pipe must not hold this thread past its watchdog
        self._child, self._sent_rows, self._written_rows = child, 0, 0
        self._reports = threading.Thread(target=self._read_reports, args=(child,), name="posedot-disk-reports", daemon=True)
        self._reports.start()
        return child

    def _reap(self) -> None:
        """A writer that died: counted, and what it had not reported written counted as lost."""
        if self._child is not None and self._child.poll() is not None:
            log.warning("the history writer died (exit %s); another is started for the next folds", self._child.returncode)
            self.counters["history_disk_errors"] += 1
            self._stop_writer()

    def _stop_writer(self) -> None:
        """A writer that died (or failed us) reaped; the rows sent to it and not reported written counted as lost
        (it may have committed up to one commit's worth of them after its last report)."""
        child, self._child = self._child, None
        if child is not None:
            child.kill()
            child.wait()
            self._reports.join(timeout=5)
            self._count_lost()

    def _count_lost(self) -> None:
        self.counters["history_disk_dropped_rows"] += max(0, self._sent_rows - self._written_rows)
        self._sent_rows = self._written_rows = 0

    def _read_reports(self, child: subprocess.Popen) -> None:
        """The writer's JSON lines: its figures into stats, its counters' growth into the service's."""
        last: dict = {}
        for line in child.stdout:
            try:
                report = json.loads(line)
            except ValueError:
                continue
            for key in self.stats:  # sums over the writers this service ran, the sizes as last reported
                if key in _SUMMED:
                    self.stats[key] += report.get(key, 0) - last.get(key, 0)
                elif key in report:
                    self.stats[key] = report[key]
            self._written_rows = report.get("written_rows", 0)
            for key in COUNTED:
                self.counters[key] += report.get(key, 0) - last.get(key, 0)
            last = report
            if report.get("problem"):
                self.disk.problem = report["problem"]
                log.warning("history writer: %s", report["problem"])


def _path() -> str:
    """This package's directory and the caller's path, for the writer process (run from a source tree too)."""
    here = str(Path(__file__).resolve().parent.parent)
    return os.pathsep.join([here, *(p for p in sys.path if p)])
