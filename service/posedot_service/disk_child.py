"""The history writer's process: frames from the service on stdin, a DiskWriter committing them, reports on stdout.

Started by disk_process.DiskProcess as `python -m posedot_service.disk_child`; it imports the disk modules
alone (no estimator, no zenoh). When the service dies, even by SIGKILL, it reads the pipe to its end, commits
what it got and exits.

Frames: a 4-byte little-endian length, a msgpack header, then the arrays' bytes:
  {"op": "fold", "names": [...], "parts": [[kind, ns, n, width], ...]}, then per part slots, keys, rows;
  {"op": "forget", "body": ..., "kind": ... or None}.
"""

from __future__ import annotations

import json
import logging
import os
import signal
import struct
import sys
import threading
from collections import Counter
from pathlib import Path

import msgpack
import numpy as np

from .disk import DiskHistory
from .disk_writer import DiskWriter, Pending

COUNTED = ("history_disk_errors", "history_disk_dropped_rows")  # the writer's counters, added to the service's


def encode(item) -> list:
    """A queued item as a frame: [length, header, arrays...]."""
    if item[0] == "forget":
        header, arrays = {"op": "forget", "body": item[1], "kind": item[2]}, []
    else:
        parts, arrays = [], []
        for kind, slots, keys, rows in item[1]:
            ns = keys.dtype.kind == "i"
            arrays += [np.ascontiguousarray(slots, "<i8"), np.ascontiguousarray(keys, "<i8" if ns else "<f8"),
                       np.ascontiguousarray(rows, "<f8")]
            parts.append([kind, ns, len(keys), rows.shape[1]])
        header = {"op": "fold", "names": item[2], "parts": parts}
    head = msgpack.packb(header)
    return [struct.pack("<I", len(head)), head, *arrays]


def _read_exact(stream, n: int) -> bytes | None:
    data = stream.read(n)
    return data if data is not None and len(data) == n else None


def read_frames(stream, writer: Pending) -> None:
    """Frames from stream into writer until the stream ends (or breaks off mid-frame)."""
    while (size := _read_exact(stream, 4)) is not None:
        head = _read_exact(stream, struct.unpack("<I", size)[0])
        if head is None:
            return
        header = msgpack.unpackb(head)
        if header["op"] == "forget":
            writer.forget(header["body"], header["kind"])
            continue
        folded = []
        for kind, ns, n, width in header["parts"]:
            raw = _read_exact(stream, 8 * n * (2 + width))
            if raw is None:
                return
            slots = np.frombuffer(raw, "<i8", n)
            keys = np.frombuffer(raw, "<i8" if ns else "<f8", n, 8 * n)
            rows = np.frombuffer(raw, "<f8", n * width, 16 * n).reshape(n, width)
            folded.append((kind, slots, keys, rows))
        writer.submit(folded, header["names"])


def main(argv: list[str] | None = None) -> int:
    """The writer process: path, duration, max_samples, max_bytes; frames on stdin, reports on stdout."""
    path, duration, max_samples, max_bytes = argv if argv is not None else sys.argv[1:]
    for sig in (signal.SIGINT, signal.SIGTERM):  # the service ends it, by closing the pipe: a signal to the
        signal.signal(sig, signal.SIG_IGN)       # whole group (Ctrl-C, systemd) must not cut its last commits
    try:
        os.nice(19)  # the lowest priority: where the cores are contended, the service runs first
    except OSError:
        pass
    logging.basicConfig(level=logging.WARNING, format="posedot history writer: %(message)s")
    disk = DiskHistory(Path(path), float(duration), int(max_samples), int(max_bytes))
    counters: Counter = Counter()
    if not disk.attach():
        counters["history_disk_errors"] += 1
        print(json.dumps({**counters, "problem": disk.problem or "cannot open the history file"}), flush=True)
        return 1
    writer = DiskWriter(disk, 1 << 62, counters)  # the service bounds what waits
    running = threading.Event()
    running.set()

    def report() -> None:
        try:
            print(json.dumps({**writer.stats, **{k: counters[k] for k in COUNTED}}), flush=True)
        except (OSError, ValueError):  # the service is gone: the commits go on to the pipe's end all the same
            sys.stdout = open(os.devnull, "w")

    thread = threading.Thread(target=writer.run, args=(running, report), name="commits")
    thread.start()
    try:
        read_frames(sys.stdin.buffer, writer)
    finally:
        running.clear()
        thread.join()
        writer.finish()
        report()
    return 0


if __name__ == "__main__":
    sys.exit(main())
