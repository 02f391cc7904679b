"""The tick log: columns built from Python values match pyarrow's own conversion, and a
log round-trips through the Arrow stream to Parquet with its header."""

from __future__ import annotations

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from transport.tick_log import TickLog, column, read_header, recover

KINDS = {"int64": pa.int64(), "float64": pa.float64(), "bool": pa.bool_(), "string": pa.string()}

ints = st.one_of(st.integers(-(2**63), 2**63 - 1), st.integers(-5, 5).map(np.int64))
floats = st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.integers(-(2**53), 2**53), st.floats(width=32).map(np.float32))
anything = st.one_of(st.none(), st.booleans(), st.integers(-10, 10), st.floats(-1e3, 1e3), st.text(max_size=5))
VALUES = {
    "int64": st.lists(st.one_of(ints, st.none()), max_size=20),
    "float64": st.lists(st.one_of(floats, st.none()), max_size=20),
    "bool": st.lists(st.one_of(st.booleans(), st.booleans().map(np.bool_), st.none()), max_size=20),
    "string": st.lists(st.one_of(st.text(max_size=8), st.none()), max_size=20),
}


def _plain(array: pa.Array) -> list:
    """The values, with NaN made comparable (NaN != NaN)."""
    return [("nan" if isinstance(v, float) and v != v else v) for v in array.to_pylist()]


def _outcome(fn):
    try:
        return ("ok", fn())
    except (pa.ArrowException, TypeError, ValueError, OverflowError) as exc:
        return ("error", type(exc))


@pytest.mark.parametrize("kind", sorted(KINDS))
@settings(max_examples=60, deadline=None)
@given(data=st.data())
def test_column_equals_pyarrows_conversion(kind, data):
    values = data.draw(st.one_of(VALUES[kind], st.lists(anything, max_size=6)))
    ours, ref = _outcome(lambda: column(values, kind)), _outcome(lambda: pa.array(values, type=KINDS[kind]))
    assert ours[0] == ref[0], (values, ours, ref)
    if ours[0] == "ok":
        assert ours[1].type == KINDS[kind]
        assert _plain(ours[1]) == _plain(ref[1]), values


def test_a_log_round_trips_to_parquet_with_its_header(tmp_path):
    log = TickLog(tmp_path / "plant", {"tick": "int64", "x": "float64", "ok": "bool", "note": "string"}, {"process": "plant"})
    for k in range(5):
        log.append({"tick": k, "x": k / 2, "ok": k % 2 == 0, "note": "é" * k})
    path = log.close({"stopped_by": "completed"})
    table = pq.read_table(path)
    assert table.column("tick").to_pylist() == [0, 1, 2, 3, 4]
    assert table.column("x").to_pylist() == [0.0, 0.5, 1.0, 1.5, 2.0]
    assert table.column("ok").to_pylist() == [True, False, True, False, True]
    assert table.column("note").to_pylist() == ["", "é", "éé", "ééé", "éééé"]
    assert read_header(path) == {"process": "plant", "stopped_by": "completed"}
    assert not (tmp_path / "plant.arrows").exists()


def test_a_stream_left_by_a_dead_process_is_recovered(tmp_path):
    log = TickLog(tmp_path / "ctrl", {"tick": "int64"}, {"process": "controller"})
    for k in range(3):
        log.append({"tick": k})
    log.flush(wait=True)  # what a killed process leaves behind: the stream, no Parquet
    path = recover(tmp_path / "ctrl.arrows", "killed")
    assert pq.read_table(path).column("tick").to_pylist() == [0, 1, 2]
    assert read_header(path)["recovered"] is True


def test_a_stream_left_empty_by_a_process_that_died_at_once_is_removed_not_fatal(tmp_path):
    (tmp_path / "ctrl.arrows").write_bytes(b"")  # died before its first flush
    assert recover(tmp_path / "ctrl.arrows", "killed") is None
    assert not (tmp_path / "ctrl.arrows").exists() and not (tmp_path / "ctrl.parquet").exists()


class _BlockedWriter:
    """Stands in for the Arrow stream writer: every write waits until ``release`` is set
    (a disk that stalls), then goes to the real writer."""

    def __init__(self, real, release):
        self.real, self.release, self.entered = real, release, 0

    def write_batch(self, batch):
        self.entered += 1
        self.release.wait(timeout=5.0)  # bounded: a loop that blocks here fails the test instead of hanging it
        self.real.write_batch(batch)

    def close(self):
        self.real.close()


def test_a_stalled_disk_does_not_block_the_loop_and_loses_nothing(tmp_path):
    import threading

    log = TickLog(tmp_path / "plant", {"tick": "int64"}, {"process": "plant"})
    release = threading.Event()
    log._writer = blocked = _BlockedWriter(log._writer, release)
    for k in range(100):
        log.append({"tick": k})
        if k % 10 == 9:
            log.flush()  # returns although the writer is stuck in its first write
    assert not release.is_set() and blocked.entered <= 1
    release.set()
    path = log.close()
    assert pq.read_table(path).column("tick").to_pylist() == list(range(100))


def test_a_failed_write_is_raised_in_the_loop_naming_the_log(tmp_path):
    class Failing:
        def write_batch(self, batch):
            raise OSError("No space left on device")

        def close(self):
            pass

    log = TickLog(tmp_path / "ctrl", {"tick": "int64"}, {"process": "controller"})
    log._writer = Failing()
    log.append({"tick": 0})
    with pytest.raises(OSError, match=r"ctrl\.arrows: writing the tick log failed: No space left on device"):
        log.flush(wait=True)
