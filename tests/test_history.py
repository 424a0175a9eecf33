"""The service's bounded histories against a plain per-body model of the same rules."""

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from posedot_service.history import Histories
from posedot_service.timerange import TimeRange

WIDTH = 3


def _model(rows_of_slot, max_rows, span):
    """What a slot must hold: the last max_rows rows, none older than the newest minus span."""
    kept = rows_of_slot[-max_rows:]
    newest = kept[-1][0]
    return [(k, r) for k, r in kept if k >= newest - span]


batches = st.lists(st.tuples(st.integers(0, 400), st.integers(0, 2**32 - 1)), min_size=1, max_size=8)  # (rows, seed)


@settings(max_examples=60, deadline=None)
@given(batches=batches, max_rows=st.integers(1, 60), duration=st.integers(0, 100), ns=st.booleans())
def test_every_slot_holds_what_the_rules_keep_through_growth_and_compaction(batches, max_rows, duration, ns):
    unit = 10**9 if ns else 1  # whole steps: exact in both time types
    table = Histories(WIDTH, float(duration), max_rows, ns=ns)
    clock = [0] * 6
    seen: dict = {}
    counter = 0
    for size, seed in batches:
        rng = np.random.default_rng(seed)
        slots, keys, rows = [], [], []
        for slot, step in zip(rng.integers(0, 6, size).tolist(), rng.integers(1, 4, size).tolist()):
            clock[slot] += step
            counter += 1
            row = (float(counter), float(slot), -float(counter))
            slots.append(slot)
            keys.append(clock[slot] * unit)
            rows.append(row)
            seen.setdefault(slot, []).append((clock[slot] * unit, row))
        table.append(np.array(slots, np.int64), np.array(keys, np.int64 if ns else np.float64), np.array(rows).reshape(-1, WIDTH))
        for slot in range(6):
            if slot not in seen:
                assert table.count(slot) == 0 and table.last_key(slot) is None
                continue
            want = _model(seen[slot], max_rows, duration * unit)
            assert table.count(slot) == len(want)
            assert table.keys(slot).tolist() == [k for k, _ in want]
            assert table.rows(slot).tolist() == [list(r) for _, r in want]
            assert table.last_key(slot) == want[-1][0]
            assert type(table.last_key(slot)) is (int if ns else float)  # a Python number of the stream's own type
            assert table.keys(slot).dtype == (np.int64 if ns else np.float64)


def test_select_is_in_seconds_with_open_and_closed_bounds():
    table = Histories(WIDTH, 600.0, 1000, ns=True)
    keys = np.arange(10, dtype=np.int64) * 10**9 + 1_700_000_000 * 10**9
    table.append(np.zeros(10, np.int64), keys, np.zeros((10, WIDTH)))
    t0 = 1_700_000_000.0
    assert table.select(0, TimeRange(t0 + 2, t0 + 5)) == slice(2, 6)
    assert table.select(0, TimeRange(t0 + 2, t0 + 5, start_open=True, end_open=True)) == slice(3, 5)
    assert table.select(0, TimeRange()) == slice(0, 10)
    assert table.select(0, TimeRange(t0 + 20, t0 + 30)) == slice(10, 10)


def test_a_slow_body_touches_only_about_twice_its_own_history():
    table = Histories(WIDTH, 1.0, 2000, ns=False)  # 1 s: 1000 rows of the fast body, 10 of the slow one
    t_fast = np.arange(20_000) / 1000.0
    t_slow = np.arange(200) / 10.0
    keys = np.concatenate([t_fast, t_slow])
    slots = np.concatenate([np.ones(len(t_fast), np.int64), np.zeros(len(t_slow), np.int64)])
    order = np.argsort(keys, kind="stable")
    table.append(slots[order], keys[order], np.zeros((len(keys), WIDTH)))
    assert table.count(1) == 1001 and table.count(0) == 11  # both ends of the closed 1 s span
    assert table._keys.shape[1] >= 2048
    start, end = table._bounds[0]
    assert end <= 2 * 11 + 1  # moved to the front each time, not run along the whole capacity
