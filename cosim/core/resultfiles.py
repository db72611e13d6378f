"""The results of a run as files, one reader and one writer for each format: results.csv
(one row per line, what fmpy.util.read_csv reads, what survives a kill) and results.parquet
(columnar, for long runs), read back a block at a time by StoredResults, whole as Results."""
from __future__ import annotations

import csv as _csv
import io
import itertools
import math
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .component import ComponentError

FORMATS = ("csv", "parquet")
# pyarrow's memory from malloc, for the whole process if pyarrow is not imported yet (its readers
# take the C++ default pool, which only this sets): its default, mimalloc, keeps what a block
# freed, and a long run's memory grew with it (+19 % from 1 to 10 minutes at 1 ms)
os.environ.setdefault("ARROW_DEFAULT_MEMORY_POOL", "system")


@dataclass
class Results:
    names: list[str]      # the recorded signals, without time
    rows: np.ndarray      # samples x (1 + len(names)), time first
    # the columns a float64 cannot hold (64-bit integers, String, Binary): name -> values, exact
    # (their column in rows holds the nearest float, or NaN)
    exact: dict = field(default_factory=dict)

    @property
    def time(self) -> np.ndarray:
        return self.rows[:, 0]

    @property
    def end_time(self) -> float:
        """The time of the last sample (0 if none)."""
        return float(self.rows[-1, 0]) if len(self.rows) else 0.0

    def __getitem__(self, name: str) -> np.ndarray:
        if name in self.exact:
            return self.exact[name]
        return self.rows[:, 1 + self.names.index(name)]

    def __len__(self):
        return len(self.rows)

    def blocks(self, names: list[str], size: int = 0):
        """time and the named (numeric) columns, as one block (the run is in memory)."""
        columns = [0] + [1 + self.names.index(n) for n in names]
        yield self.rows[:, columns]

    def to_pandas(self):
        """A pandas DataFrame indexed by time, one column per signal (64-bit integers, Strings
        and Binary exact, as objects)."""
        import pandas as pd
        frame = pd.DataFrame(self.rows[:, 1:], columns=self.names, index=pd.Index(self.time, name="time"))
        for name, values in self.exact.items():
            frame[name] = pd.Series(list(values), index=frame.index, dtype=object)
        return frame

    def write_csv(self, path: str | Path) -> None:
        out = ResultsFile(path, self.names)
        out.write(self.rows, {self.names.index(n): v for n, v in self.exact.items()})
        out.close()

    @classmethod
    def read_csv(cls, path: str | Path) -> "Results":
        """A results.csv, also one whose writer was killed in the middle of a line (the cut
        line is left out)."""
        return open_results(path).load()


def _cell(value) -> str:
    """A value the float columns cannot hold, as CSV text: integers in full, Binary as hex
    digits (as start values are given), String quoted as RFC 4180 says."""
    if isinstance(value, (bytes, bytearray)):
        return value.hex()
    if isinstance(value, str):
        return '"' + value.replace('"', '""') + '"'
    return str(int(value))


def _as_float(value) -> float:
    return float(value) if isinstance(value, (int, float, np.integer, np.floating)) else math.nan


def _csv_text(rows: np.ndarray, exact: dict) -> str:
    """rows (and the exact columns' values for the same rows) as CSV lines."""
    text = io.StringIO()
    if not exact:
        np.savetxt(text, rows, delimiter=",", fmt="%.17g")
        return text.getvalue()
    for i, row in enumerate(rows):
        cells = ["%.17g" % x for x in row]
        for col, values in exact.items():
            cells[col + 1] = _cell(values[i])
        text.write(",".join(cells) + "\n")
    return text.getvalue()


class ResultsError(ComponentError):
    """The results cannot be written (the disk is full, the file too large, the folder gone)."""


class ResultsFile:
    """results.csv written while a run goes: the header at once, then each block of rows the
    Recorder hands over, each write straight to the operating system (no buffer), so that a
    killed process (SIGKILL, out of memory) loses only the rows not yet handed over (and may
    leave its last line cut, which the reader leaves out). A write that fails (a full disk) is
    cut back to the whole rows before it and raises ResultsError; `written` counts the rows in
    the file, `error` says why the rest is not."""

    BLOCK = 256  # rows per write

    def __init__(self, path: str | Path, names: list[str]):
        self.path, self.names = Path(path), list(names)
        try:
            self.file = open(path, "wb", buffering=0)
        except OSError as e:
            raise ResultsError(f"cannot write {self.path} ({e.strerror})") from None
        self.written, self.error, self.end_time = 0, None, 0.0
        self._out(",".join(['"time"'] + [f'"{n}"' for n in names]) + "\n")

    def write(self, rows: np.ndarray, exact: dict | None = None) -> None:
        """rows, time first; exact: column (in names) -> the values a float cannot hold."""
        for start in range(0, len(rows), self.BLOCK):  # blocks: a full disk keeps what fits
            end = min(len(rows), start + self.BLOCK)
            self._out(_csv_text(rows[start:end], {c: v[start:end] for c, v in (exact or {}).items()}))
            self.written, self.end_time = self.written + end - start, float(rows[end - 1, 0])

    def _out(self, text: str) -> None:
        """All of text, or nothing of it: a kill leaves no half row, a full disk neither."""
        if self.error:
            raise ResultsError(self.error)
        data, end = text.encode(), self.file.tell()
        try:
            done = 0
            while done < len(data):
                done += self.file.write(data[done:])
        except OSError as e:
            os.ftruncate(self.file.fileno(), end)
            self.file.seek(end)
            self.error = (f"cannot write {self.path} ({e.strerror}): the {self.written} rows before "
                          "are kept")
            raise ResultsError(self.error) from None

    def room(self) -> tuple[int | None, str]:
        return _room(self.path)

    def results(self) -> "StoredResults":
        """What is in the file, read from it when asked."""
        return StoredResults(self.path, self.names, self.written, self.end_time)

    def close(self) -> None:
        self.file.close()


class StoredResults:
    """The results in a file, read a block at a time: what the summary and the plots of a long
    run use, so that they need no more memory than a short run's."""

    BLOCK = 8192  # rows read at a time: a few MiB

    def __init__(self, path: str | Path, names: list[str], count: int | None = None,
                 end_time: float | None = None):
        self.path, self.names = Path(path), list(names)
        self.count = count  # None: every whole row in the file
        self._end_time = end_time
        self.timing = self.pacing = None

    @property
    def end_time(self) -> float:
        """The time of the last sample (0 if none), without reading them all if the writer said."""
        if self._end_time is None:
            self._end_time = max((float(b[-1, 0]) for b in self.blocks([]) if len(b)), default=0.0)
        return self._end_time

    def __len__(self):
        if self.count is None:
            self.count = sum(len(r) for r, _ in self._rows(self.BLOCK))
        return self.count

    @property
    def time(self) -> np.ndarray:
        return self.load().time

    def blocks(self, names: list[str], size: int = 0):
        """time and the named (numeric) columns, `size` rows (or BLOCK) at a time."""
        columns = [0] + [1 + self.names.index(n) for n in names]
        for rows, _ in self._rows(size or self.BLOCK):
            yield rows[:, columns]

    def to_pandas(self):
        """All of it as a pandas DataFrame (see Results.to_pandas)."""
        return self.load().to_pandas()

    def load(self) -> Results:
        """All of it in memory."""
        parts = list(self._rows(self.BLOCK))
        if not parts:
            return Results(self.names, np.empty((0, len(self.names) + 1)))
        rows = np.concatenate([r for r, _ in parts])
        columns = sorted({c for _, e in parts for c in e})  # a block's exact may be plain floats in another
        exact = {self.names[c]: np.concatenate([e[c] if c in e else r[:, c + 1].astype(np.int64).astype(object)
                                                for r, e in parts]) for c in columns}
        return Results(self.names, rows, exact)

    def _rows(self, size: int):
        if self.path.suffix == ".parquet":
            yield from _parquet_rows(self.path, self.names, size, self.count)
        else:
            yield from _csv_rows(self.path, len(self.names) + 1, size, self.count)


def open_results(path: str | Path) -> StoredResults:
    """results.csv or results.parquet (by the name's ending), to read."""
    path = Path(path)
    if path.suffix == ".parquet":
        names = _parquet_names(path)
    else:
        with open(path, newline="") as f:
            header = f.readline()
        if not header:
            raise ValueError(f"{path} is empty")
        names = next(_csv.reader([header]))
    if not names or names[0] != "time":
        raise ValueError(f"{path}: the first column is {names[0] if names else 'missing'!r}, not time")
    return StoredResults(path, names[1:])


def _csv_rows(path: Path, width: int, size: int, count: int | None):
    """(float rows, exact columns) of `size` rows at a time; a last line cut by a kill is left
    out, and no more than count rows are read."""
    left = math.inf if count is None else count
    with open(path, newline="") as f:
        f.readline()
        while left > 0:
            lines = list(itertools.islice(f, int(min(size, left))))
            while lines and lines[-1].count('"') + sum(l.count('"') for l in lines[:-1]) & 1:
                more = f.readline()  # a String with a line break in it: its row goes on
                if not more:
                    break
                lines[-1] += more
            if lines and not lines[-1].endswith("\n"):
                lines.pop()  # cut by a kill
            if not lines:
                return
            left -= len(lines)
            yield _parse_csv(lines, width, path)


def _parse_csv(lines: list[str], width: int, path) -> tuple[np.ndarray, dict]:
    """Rows of numbers (numpy's parser), or of numbers and columns of integers too large for a
    float, strings or hex Binary (the csv module's)."""
    if not any('"' in line for line in lines):
        try:
            rows = np.loadtxt(lines, delimiter=",", ndmin=2)
        except ValueError:
            rows = None
        if rows is not None and rows.shape[1] == width and _exact_floats(lines, rows):
            return rows, {}
    table = list(_csv.reader(lines))
    if any(len(r) != width for r in table):
        raise ValueError(f"{path}: a row does not have the {width} columns of the header")
    rows, exact = np.empty((len(table), width)), {}
    for col in range(width):
        cells = [r[col] for r in table]
        try:
            rows[:, col] = [float(c) for c in cells]
            if col and any(_is_big_int(c) for c in cells):
                exact[col - 1] = np.array([int(c) for c in cells], dtype=object)
        except ValueError:
            if col == 0:
                raise ValueError(f"{path}: a time that is not a number") from None
            rows[:, col] = math.nan
            exact[col - 1] = np.array(cells, dtype=object)
    return rows, exact


def _is_big_int(cell: str) -> bool:
    """An integer a float64 would round (beyond 2**53)."""
    c = cell.lstrip("+-")
    return c.isdigit() and abs(int(cell)) > 2 ** 53


def _exact_floats(lines, rows) -> bool:
    """No integer among the cells that a float rounded."""
    return not (np.abs(rows) > 2 ** 53).any() or not any(
        _is_big_int(c) for line in lines for c in line.rstrip().split(","))


class ParquetFile:
    """results.parquet written while a run goes: the blocks the Recorder hands over gathered
    into row groups of ROW_GROUP rows (few row groups: the footer's metadata stays small).
    Columnar and compressed, for long runs; Parquet's footer is written at close, so that a run
    stopped by a signal or a failed component is readable with every row, but one killed with
    SIGKILL or stopped by a full disk is not (results.csv is the format that survives those)."""

    ROW_GROUP = 65536

    def __init__(self, path: str | Path, names: list[str], kinds: list[str] | None = None):
        import pyarrow as pa
        import pyarrow.parquet as pq
        self.path, self.names, self.written, self.error = Path(path), list(names), 0, None
        self.end_time = 0.0
        self.pending: list = []  # tables not yet in a row group
        self.pending_rows = 0
        kinds = kinds or ["Real"] * len(names)
        types = {"Real": pa.float64(), "Int64": pa.int64(), "UInt64": pa.uint64(),
                 "String": pa.string(), "Binary": pa.binary()}
        self.types = [types.get(k, pa.float64()) for k in kinds]
        self.schema = pa.schema([("time", pa.float64())] + list(zip(self.names, self.types)))
        try:
            self.writer = pq.ParquetWriter(str(path), self.schema, compression="zstd")
        except OSError as e:
            raise ResultsError(f"cannot write {self.path} ({e.strerror or e})") from None

    def write(self, rows: np.ndarray, exact: dict | None = None) -> None:
        import pyarrow as pa
        if self.error:
            raise ResultsError(self.error)
        exact = exact or {}
        arrays = [pa.array(rows[:, 0])] + [
            pa.array(list(exact[c]), type=self.types[c]) if c in exact else pa.array(rows[:, c + 1])
            for c in range(len(self.names))]
        self.pending.append(pa.Table.from_arrays(arrays, schema=self.schema))
        self.pending_rows += len(rows)
        self.end_time = float(rows[-1, 0]) if len(rows) else self.end_time
        if self.pending_rows >= self.ROW_GROUP:
            self._row_group()

    def _row_group(self) -> None:
        import pyarrow as pa
        if not self.pending:
            return
        try:
            self.writer.write_table(pa.concat_tables(self.pending), row_group_size=self.pending_rows)
        except OSError as e:
            self.error = f"cannot write {self.path} ({e.strerror or e}): the {self.written} rows before are kept"
            raise ResultsError(self.error) from None
        finally:
            self.pending, rows, self.pending_rows = [], self.pending_rows, 0
        self.written += rows

    def results(self) -> StoredResults:
        """What the file holds once closed."""
        return StoredResults(self.path, self.names, self.written + self.pending_rows, self.end_time)

    def room(self) -> tuple[int | None, str]:
        return _room(self.path)  # compression gains little on measured values

    def close(self) -> None:
        try:
            if not self.error:
                self._row_group()
        except ResultsError:
            pass  # said in error
        try:
            self.writer.close()
        except OSError as e:
            self.error = self.error or f"cannot finish {self.path} ({e.strerror or e})"


def _room(path: Path) -> tuple[int | None, str]:
    """The bytes free where path is (a bound on a run), and where that is."""
    try:
        st = os.statvfs(path.parent)
    except OSError:
        return None, ""
    return st.f_bavail * st.f_frsize, f"free in {path.parent}"


def _parquet_names(path: Path) -> list[str]:
    import pyarrow.parquet as pq
    return pq.ParquetFile(str(path)).schema_arrow.names


def _parquet_rows(path: Path, names: list[str], size: int, count: int | None):
    import pyarrow.parquet as pq
    left = math.inf if count is None else count
    # pre_buffer (pyarrow's default) reads the whole file first: a block at a time it is not
    for batch in pq.ParquetFile(str(path), pre_buffer=False).iter_batches(batch_size=size, use_threads=False):
        if left <= 0:
            return
        batch = batch.slice(0, int(min(len(batch), left)))
        left -= len(batch)
        rows, exact = np.empty((len(batch), len(names) + 1)), {}
        for col, column in enumerate(batch.columns):
            values = column.to_numpy(zero_copy_only=False)
            if values.dtype.kind in "fb" or (values.dtype.kind in "iu" and not
                                             (np.abs(values.astype(np.float64)) > 2 ** 53).any()):
                rows[:, col] = values
            else:
                exact[col - 1] = np.array([bytes(v) if isinstance(v, (bytes, bytearray)) else
                                           v.item() if isinstance(v, np.generic) else v
                                           for v in values], dtype=object)
                rows[:, col] = [_as_float(v) for v in exact[col - 1]]
        yield rows, exact


def results_file(path: Path, names: list[str], kinds: list[str]):
    """The writer for path's format: .parquet or .csv."""
    return ParquetFile(path, names, kinds) if path.suffix == ".parquet" else ResultsFile(path, names)
