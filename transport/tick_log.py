"""Per-tick logs that survive a crash.

A process appends one row per control tick. Rows are buffered and flushed as Arrow
record batches to an IPC *stream* file (``NAME.arrows``) at least every
``flush_s`` seconds, so a process killed mid-run loses at most that much. On
``close`` the stream is rewritten as ``NAME.parquet`` with the header JSON in the
Parquet key-value metadata (key ``hil.header``) and the stream file removed.
:func:`recover` turns a stream left behind by a dead process into the Parquet file,
marking the header ``"recovered": true``.

The file writes happen on a writer thread, never in the control loop: under disk
pressure a ``write()`` can block for hundreds of ms, far past a realtime tick
(docs/decisions/2026-12-17-transport-waits.md). The loop only builds each batch and
queues it; ``close`` waits for the queue to drain.
"""

from __future__ import annotations

import json
import operator
import queue
import threading
import time
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.ipc as ipc
import pyarrow.parquet as pq

from transport.pacing import normal_scheduling

HEADER_KEY = b"hil.header"

_NUMPY = {"int64": np.int64, "float64": np.float64}

_TYPES = {
    "int64": pa.int64(),
    "float64": pa.float64(),
    "bool": pa.bool_(),
    "string": pa.string(),
}


class TickLog:
    """Column buffer -> Arrow stream -> Parquet. ``columns`` maps name -> dtype name."""

    def __init__(self, path: Path, columns: dict[str, str], header: dict, flush_s: float = 0.25) -> None:
        unknown = {c: t for c, t in columns.items() if t not in _TYPES}
        if unknown:
            raise ValueError(f"unknown column types {unknown}: expected one of {sorted(_TYPES)}")
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        self.parquet_path = Path(path).with_suffix(".parquet")
        self.stream_path = Path(path).with_suffix(".arrows")
        self.header = dict(header)
        self.schema = pa.schema([(c, _TYPES[t]) for c, t in columns.items()])
        self._columns = list(columns)
        self._kinds = dict(columns)
        # a row is kept as the tuple of its values in column order (one C call per append);
        # flush transposes the tuples into columns
        getter = operator.itemgetter(*self._columns)
        self._values = getter if len(self._columns) > 1 else (lambda row: (getter(row),))
        self._buffer: list[tuple] = []
        self._rows = 0
        self._flush_ns = int(flush_s * 1e9)
        self._last_flush_ns = time.monotonic_ns()
        self._writer = ipc.new_stream(str(self.stream_path), self.schema.with_metadata({HEADER_KEY: json.dumps(self.header)}))
        self._closed = False
        self._warm_up()
        self._queue: queue.SimpleQueue = queue.SimpleQueue()
        self._write_error: BaseException | None = None
        self._thread = threading.Thread(target=self._write_batches, name=f"ticklog-{self.stream_path.stem}", daemon=True)
        self._thread.start()

    def _write_batches(self) -> None:
        """The writer thread: write each queued batch to the stream; ``None`` ends it."""
        normal_scheduling()
        while True:
            batch = self._queue.get()
            if batch is None:
                return
            if isinstance(batch, threading.Event):  # flush(wait=True): everything before it is written
                batch.set()
                continue
            if self._write_error is None:
                try:
                    self._writer.write_batch(batch)
                except BaseException as exc:  # reported by the next flush / close, in the loop's thread
                    self._write_error = exc

    def _raise_write_error(self) -> None:
        if self._write_error is not None:
            raise OSError(f"{self.stream_path}: writing the tick log failed: {self._write_error}") from self._write_error

    def _warm_up(self) -> None:
        """Build and serialise one throw-away batch now, so the first real flush inside the
        control loop does not pay pyarrow's one-time set-up (measured ~190 ms here)."""
        defaults = {"int64": 0, "float64": 0.0, "bool": False, "string": ""}
        arrays = [column([defaults[kind]], kind) for kind in self._kinds.values()]
        sink = pa.BufferOutputStream()
        with ipc.new_stream(sink, self.schema) as writer:
            writer.write_batch(pa.record_batch(arrays, schema=self.schema))

    def append(self, row: dict) -> None:
        self._buffer.append(self._values(row))  # KeyError names a missing column
        self._rows += 1
        if time.monotonic_ns() - self._last_flush_ns >= self._flush_ns:
            self.flush()

    @property
    def rows(self) -> int:
        return self._rows

    def flush(self, wait: bool = False) -> None:
        """Queue the buffered rows for the writer thread; with ``wait``, return once they
        (and all before them) are in the stream file."""
        if self._buffer:
            self._raise_write_error()
            columns = zip(*self._buffer)
            batch = pa.record_batch([column(list(values), self._kinds[c]) for c, values in zip(self._columns, columns)],
                                    schema=self.schema)
            self._queue.put(batch)
            self._buffer = []
        self._last_flush_ns = time.monotonic_ns()
        if wait and not self._closed:
            done = threading.Event()
            self._queue.put(done)
            done.wait()
            self._raise_write_error()

    def close(self, header_update: dict | None = None) -> Path:
        """Flush, write the Parquet file with the (updated) header and remove the stream."""
        if self._closed:
            return self.parquet_path
        self.flush()
        self._queue.put(None)
        self._thread.join()
        self._writer.close()
        self._closed = True
        self._raise_write_error()
        if header_update:
            self.header.update(header_update)
        _stream_to_parquet(self.stream_path, self.parquet_path, self.header)
        self.stream_path.unlink(missing_ok=True)
        return self.parquet_path


def column(values: list, kind: str) -> pa.Array:
    """One logged column as an Arrow array of type ``_TYPES[kind]``, the same as
    ``pa.array(values, type=...)`` (None is null). Plain values are laid into Arrow
    buffers directly: ``pa.array`` on Python lists imports pandas, which cost each
    process about 0.4 s of start-up here."""
    typ = _TYPES[kind]
    types = set(map(type, values))  # the checks below look at each type once, not at each value
    if not values or type(None) in types:
        return pa.array(values, type=typ)
    n = len(values)
    try:
        if kind in _NUMPY:
            ok = (int, np.integer) if kind == "int64" else (int, float, np.integer, np.floating)
            if not all(issubclass(t, ok) and not issubclass(t, (bool, np.bool_)) for t in types):
                raise ValueError("not all numbers of this kind")  # e.g. 1.5 for an int64: pyarrow refuses it
            data = np.asarray(values, dtype=_NUMPY[kind])
            return pa.Array.from_buffers(typ, n, [None, pa.py_buffer(data)])
        if kind == "bool":
            if not all(issubclass(t, (bool, np.bool_)) for t in types):
                raise ValueError("not all bool")
            bits = np.packbits(np.asarray(values, dtype=bool), bitorder="little")
            return pa.Array.from_buffers(typ, n, [None, pa.py_buffer(bits)])
        if kind == "string":
            if not all(issubclass(t, str) for t in types):
                raise ValueError("not all str")
            encoded = [v.encode("utf-8") for v in values]
            offsets = np.zeros(n + 1, dtype=np.int32)
            np.cumsum([len(b) for b in encoded], out=offsets[1:])
            return pa.Array.from_buffers(typ, n, [None, pa.py_buffer(offsets), pa.py_buffer(b"".join(encoded))])
    except (TypeError, ValueError, AttributeError, OverflowError):
        pass  # anything unusual: let pyarrow convert it (and raise its own error if it cannot)
    return pa.array(values, type=typ)


def _stream_to_parquet(stream_path: Path, parquet_path: Path, header: dict) -> int:
    batches = []
    schema = None
    try:
        with ipc.open_stream(str(stream_path)) as reader:
            schema = reader.schema
            while True:
                try:
                    batches.append(reader.read_next_batch())
                except StopIteration:
                    break
    except (pa.ArrowInvalid, OSError):
        # A stream cut off mid-batch: keep the complete batches read so far.
        if schema is None:
            raise
    table = pa.Table.from_batches(batches, schema=schema.remove_metadata())
    table = table.replace_schema_metadata({HEADER_KEY: json.dumps(header)})
    pq.write_table(table, str(parquet_path))
    return table.num_rows


def recover(stream_path: Path, note: str) -> Path | None:
    """Turn the stream file of a process that died into its Parquet file; None if there is none
    (or it holds not even its schema: the process died before its first flush; it is removed)."""
    stream_path = Path(stream_path)
    if not stream_path.exists():
        return None
    try:
        with ipc.open_stream(str(stream_path)) as reader:
            meta = reader.schema.metadata or {}
    except (pa.ArrowInvalid, OSError):
        # the process died before its first flush reached the file: nothing of it to keep
        stream_path.unlink(missing_ok=True)
        return None
    header = json.loads(meta.get(HEADER_KEY, b"{}"))
    header.update({"recovered": True, "recovered_note": note})
    parquet_path = stream_path.with_suffix(".parquet")
    _stream_to_parquet(stream_path, parquet_path, header)
    stream_path.unlink()
    return parquet_path


def read_header(parquet_path: Path) -> dict:
    meta = pq.read_schema(str(parquet_path)).metadata or {}
    return json.loads(meta.get(HEADER_KEY, b"{}"))
