"""The recorder streams rows from a writer thread, never from the stepping loop, and a
results folder's spill file holds exactly the rows handed to it."""
import threading
import time

import numpy as np
import pytest

from mm_cosim.cosim.recorder import Recorder
from mm_cosim.results import SPILL, ResultsFolder, read_spill


def _fill(rec, n):
    for k in range(n):
        rec.append(np.array([k, 2.0 * k]))


def test_rows_are_written_off_the_loop_thread_and_complete_at_close():
    seen, threads = [], set()
    block = threading.Event()

    def sink(start, blocks):
        block.wait(5)  # a slow disk: the loop must not wait for it
        threads.add(threading.current_thread().name)
        seen.append((start, np.concatenate(blocks)))

    rec = Recorder(["a", "b"], 0.0, 0.5, sink=sink, flush_s=0.0)
    _fill(rec, 600)  # flushes every 8 rows while the first write is still blocked; > 2 chunks
    assert rec.rows == 600 and not seen
    block.set()
    rec.close()
    assert threads == {"mm-cosim-results-writer"}
    starts = [s for s, _ in seen]
    assert starts == [0] + list(np.cumsum([len(b) for _, b in seen])[:-1])  # contiguous, in order
    rows = np.concatenate([b for _, b in seen])
    np.testing.assert_array_equal(rows[:, 0], np.arange(600))
    np.testing.assert_array_equal(rows[:, 1], 2.0 * np.arange(600))


def test_the_first_flush_is_counted_from_the_first_row():
    calls = []
    rec = Recorder(["a", "b"], 0.0, 1.0, sink=lambda s, b: calls.append(s), flush_s=0.2)
    time.sleep(0.3)  # instantiate/arm before the loop: not counted
    _fill(rec, 16)
    rec.close()
    assert calls == []


def test_a_failing_sink_is_raised_in_the_loop_thread():
    def sink(start, blocks):
        raise OSError(28, "No space left on device")

    rec = Recorder(["a", "b"], 0.0, 1.0, sink=sink, flush_s=0.0)
    _fill(rec, 8)
    with pytest.raises(OSError, match="No space"):
        rec.close()
    assert rec.rows == 8 and len(rec.columns()["a"]) == 8  # the rows in memory are kept


def test_the_spill_holds_the_handed_rows_and_drops_a_partial_one(tmp_path):
    names = ["u.x", "u.y", "u.z"]
    with ResultsFolder.open(tmp_path / "o") as f:
        f.begin_rows(names, 0.1, 0.002, {"u.x": "m"})
        rec = Recorder(names, 0.1, 0.002, sink=lambda s, b: f.append_rows(b), flush_s=0.0)
        rng = np.random.default_rng(1)
        data = rng.standard_normal((1000, 3))
        for row in data:
            rec.append(row)
        rec.flush()
        rec.close()
        cols, head = read_spill(tmp_path / "o" / SPILL)
        want = rec.columns()
        assert list(cols) == ["time", *names] and head["units"] == {"u.x": "m"}
        for n in want:  # bit-identical, the time column included
            np.testing.assert_array_equal(cols[n], want[n])
        # a flush of more blocks than one writev takes (a fast native loop: IOV_MAX 1024)
        more = rng.standard_normal((1500, 3))
        f.append_rows([more[k:k + 1] for k in range(1500)])
        cols, _ = read_spill(tmp_path / "o" / SPILL)
        np.testing.assert_array_equal(cols["u.z"], np.concatenate([want["u.z"], more[:, 2]]))
        with open(tmp_path / "o" / SPILL, "ab") as g:  # a write cut by SIGKILL
            g.write(b"\0" * 12)
        assert len(read_spill(tmp_path / "o" / SPILL)[0]["time"]) == 2500
