"""The recorder streams parts from a writer thread, never from the stepping loop."""
import threading

import numpy as np
import pytest

from mm_cosim.cosim.recorder import Recorder


def _fill(rec, n):
    for k in range(n):
        rec.append(np.array([k, 2.0 * k]))


def test_parts_are_written_off_the_loop_thread_and_complete_at_close():
    seen, threads = [], set()
    block = threading.Event()

    def sink(cols):
        block.wait(5)  # a slow disk: the loop must not wait for it
        threads.add(threading.current_thread().name)
        seen.append(cols)

    rec = Recorder(["a", "b"], 0.0, 0.5, sink=sink, flush_s=0.0)
    _fill(rec, 40)  # flushes every 8 rows while the first write is still blocked
    assert rec.rows == 40 and not seen
    block.set()
    rec.close()
    assert threads == {"mm-cosim-results-writer"}
    t = np.concatenate([c["time"] for c in seen])
    np.testing.assert_array_equal(t, 0.5 * np.arange(40))
    np.testing.assert_array_equal(np.concatenate([c["b"] for c in seen]), 2.0 * np.arange(40))


def test_a_failing_sink_is_raised_in_the_loop_thread():
    def sink(cols):
        raise OSError(28, "No space left on device")

    rec = Recorder(["a", "b"], 0.0, 1.0, sink=sink, flush_s=0.0)
    _fill(rec, 8)
    with pytest.raises(OSError, match="No space"):
        rec.close()
    assert rec.rows == 8 and len(rec.columns()["a"]) == 8  # the rows in memory are kept
