"""Dataset files: the .npz and .csv layouts, read into and written from plain arrays."""

from __future__ import annotations

import csv
import gzip
import io
import json
import math
import os
import re
import zipfile
import zlib
from collections.abc import Callable, Iterable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

import numpy as np

from .atomic import atomic_write
from .errors import DataError
from .memory_budget import require_fits

__all__ = [
    "CSV_DT_RTOL",
    "FLOAT32_MAX",
    "FORMAT",
    "MAX_ARRAY_BYTES",
    "VERSION",
    "FileContents",
    "dataset_suffix",
    "input_columns",
    "read_csv",
    "read_npz",
    "write_csv",
    "write_npz",
]

FORMAT = "flinn.dataset"
VERSION = 1
#: Relative tolerance on the time steps of a CSV's ``t`` column.
CSV_DT_RTOL = 1e-6
_CSV_RESERVED = ("trajectory", "t", "u")
_INPUT_COLUMN = re.compile(r"u[0-9]+")
#: The largest array (bytes of data) an .npz member may declare: far above any dataset flinn
#: trains on, far below what a header that lies about its shape could make numpy allocate.
MAX_ARRAY_BYTES = 8 * 2**30
#: The largest magnitude a state or input may have: float32's largest finite value.
FLOAT32_MAX = float(np.finfo(np.float32).max)
#: The arrays of an .npz that flinn reads; any other member is never read.
NPZ_KEYS = frozenset({"x", "u", "dt", "lengths", "metadata"})
_NPY_MAGIC = b"\x93NUMPY"
_CHUNK_BYTES = 2**24
_MAX_NPY_HEADER = 10_000  # numpy's own default limit; real headers are about 100 bytes
_MAX_QUOTE = 60

PathLike = str | os.PathLike


@dataclass(frozen=True)
class FileContents:
    """What a dataset file holds, not yet validated (``Dataset`` checks it).

    ``x`` and ``u`` are dense arrays (N, K+1, n) and (N, K+1) (or (N, K+1, m) for ``m >= 2``
    inputs), or lists of N arrays (K_i+1, n) and (K_i+1,) (or (K_i+1, m)). ``dt`` is
    seconds as stored (a CSV's is its ``t`` step).
    ``system``, ``state_names`` and ``metadata`` are None where the file has none.
    """

    x: np.ndarray | list[np.ndarray]
    u: np.ndarray | list[np.ndarray]
    dt: Any
    system: Any = None
    state_names: Any = None
    metadata: Any = None


def dataset_suffix(path: PathLike) -> str:
    """``".npz"`` or ``".csv"`` (lower case; a gzipped ``.csv.gz`` is ``".csv"``), from
    ``path``'s name; DataError for any other."""
    if _is_gzip(path):
        inner = Path(path).with_suffix("").suffix.lower()
        if inner != ".csv":
            raise DataError(
                f"{path}: flinn reads gzipped CSV files (.csv.gz), not {inner or '(none)'!r}.gz; "
                "use .npz, .csv or .csv.gz"
            )
        return ".csv"
    suffix = Path(path).suffix.lower()
    if suffix not in (".npz", ".csv"):
        raise DataError(
            f"{path}: unknown dataset file type {suffix or '(none)'!r}; use .npz, .csv or .csv.gz"
        )
    return suffix


def _is_gzip(path: PathLike) -> bool:
    """Whether ``path`` names a gzipped file (``.gz``)."""
    return Path(path).suffix.lower() == ".gz"


def _open_text(path: PathLike, mode: str, encoding: str) -> IO[str]:
    """A text file for the csv module: plain, or through gzip for a ``.gz`` name."""
    if _is_gzip(path):
        return gzip.open(path, mode + "t", newline="", encoding=encoding)
    return open(path, mode, newline="", encoding=encoding)


def _write_file(path: Path, mode: str, write: Callable[[IO[Any]], None]) -> None:
    # A file object, not a name: np.savez would append ".npz" to the temporary name.
    with open(path, mode, **({} if "b" in mode else {"newline": "", "encoding": "utf-8"})) as f:
        write(f)


def _write_gzip_text(path: Path, write: Callable[[IO[Any]], None]) -> None:
    # mtime=0: the same data give the same bytes.
    with open(path, "wb") as raw, gzip.GzipFile(fileobj=raw, mode="wb", mtime=0) as gz:
        with io.TextIOWrapper(gz, encoding="utf-8", newline="") as f:
            write(f)


# ----- .npz ---------------------------------------------------------------------------------


def write_npz(
    path: PathLike,
    x: np.ndarray,
    u: np.ndarray,
    dt: float,
    *,
    lengths: np.ndarray | None,
    system: str | None,
    state_names: Sequence[str],
    metadata: dict[str, Any],
) -> None:
    """Write an .npz atomically: ``x``, ``u`` (``lengths`` None), or stacked samples.

    Dense: ``x`` (N, K+1, n), ``u`` (N, K+1) or, for ``m >= 2`` inputs, (N, K+1, m).
    Ragged: ``x`` (sum K_i+1, n), ``u`` (sum K_i+1,) or (sum K_i+1, m), and ``lengths``
    (N,) int64. The key is ``u`` whatever ``m``. Plus ``dt`` (float64 scalar) and ``metadata``,
    a JSON header string holding the format, version, system, state names and metadata.
    """
    header = {
        "format": FORMAT,
        "version": VERSION,
        "system": system,
        "state_names": list(state_names),
        "metadata": metadata,
    }
    arrays = {"x": x, "u": u} if lengths is None else {"x": x, "u": u, "lengths": lengths}
    arrays["dt"] = np.array(dt, dtype=np.float64)
    arrays["metadata"] = np.array(json.dumps(header))
    atomic_write(path, lambda tmp: _write_file(tmp, "wb", lambda f: np.savez(f, **arrays)))


def read_npz(path: PathLike) -> FileContents:
    """Read a file written by :func:`write_npz`, or a plain .npz with x, u, dt."""
    arrays, names = _npz_members(path)
    missing = [key for key in ("x", "u", "dt") if key not in arrays]
    if missing:
        raise DataError(
            f"{path}: not a flinn dataset: missing array(s) {', '.join(missing)} "
            f"(found: {', '.join(sorted(names)) or 'none'}; need x, u, dt)"
        )
    header = _parse_header(path, arrays.get("metadata"))
    x, u, dt = arrays["x"], arrays["u"], arrays["dt"]
    try:
        if dt.size != 1:
            raise DataError(f"dt must be a scalar, got shape {dt.shape}")
        if dt.dtype.kind not in "iuf":
            raise DataError(f"dt must be a real number of seconds, got dtype {dt.dtype}")
        if "lengths" in arrays:
            x, u = _unflatten(x, u, arrays["lengths"])
    except DataError as error:
        raise DataError(f"{path}: {error}") from None
    return FileContents(
        x,
        u,
        dt=dt.reshape(()).item(),
        system=header.get("system"),
        state_names=header.get("state_names"),
        metadata=header.get("metadata"),
    )


def _npz_members(path: PathLike) -> tuple[dict[str, np.ndarray], list[str]]:
    """The arrays flinn uses (:data:`NPZ_KEYS`) of an .npz, and the names of all its
    members; DataError for anything unreadable, pickled or oversized. Other members are
    listed but never read.

    The archive is read with :mod:`zipfile` and each member's .npy header is checked before
    any of its data is read, so a file that lies about its shapes cannot make flinn allocate
    memory it does not hold, and nothing is ever unpickled. Together the arrays read may
    take at most half this machine's memory.
    """
    try:
        with open(path, "rb") as f:
            if f.read(len(_NPY_MAGIC)) == _NPY_MAGIC:
                raise DataError(f"{path}: holds a single .npy array, not an .npz dataset")
            f.seek(0)
            with zipfile.ZipFile(f) as archive:
                chosen = _used_members(path, archive)
                total = sum(_declared_bytes(path, archive, info, key) for key, info in chosen)
                require_fits(total, f"{path}: its arrays", "use a smaller dataset", error=DataError)
                members: dict[str, np.ndarray] = {}
                for key, info in chosen:
                    members[key] = _read_member(path, archive, info, key)
                names = [i.filename.removesuffix(".npy") for i in archive.infolist()]
                return members, names
    except DataError:
        raise
    except OSError as error:
        raise _unreadable_file(path, error) from None
    except (
        ValueError,
        EOFError,
        OverflowError,
        zipfile.BadZipFile,
        NotImplementedError,
        RuntimeError,
    ) as error:
        raise DataError(f"{path}: not a readable .npz archive ({_one_line(error)})") from None


def _used_members(path: PathLike, archive: zipfile.ZipFile) -> list[tuple[str, zipfile.ZipInfo]]:
    """``(key, member)`` of the arrays flinn reads; the rest of the archive is skipped."""
    chosen: dict[str, zipfile.ZipInfo] = {}
    for info in archive.infolist():
        key = info.filename.removesuffix(".npy")
        if key not in NPZ_KEYS:
            continue
        if key in chosen:
            raise DataError(f"{path}: array {key!r} appears twice in the archive")
        chosen[key] = info
    return list(chosen.items())


#: What numpy and zipfile raise on a damaged member (besides flinn's own DataError).
_MEMBER_READ_ERRORS = (
    ValueError,
    OSError,
    EOFError,
    OverflowError,
    zipfile.BadZipFile,
    zlib.error,
    NotImplementedError,
    RuntimeError,
)


@contextmanager
def _member_read_errors(where: str) -> Iterator[None]:
    """Turn what reading a damaged archive member raises into one DataError naming ``where``
    (a DataError raised inside passes through as it is)."""
    try:
        yield
    except DataError:
        raise
    except _MEMBER_READ_ERRORS as error:
        raise DataError(f"{where} is unreadable ({_one_line(error)})") from None


def _declared_bytes(
    path: PathLike, archive: zipfile.ZipFile, info: zipfile.ZipInfo, key: str
) -> int:
    """The bytes reading a member would take: what its .npy header declares, at most what
    the member holds (a header that claims more is refused when the member is read). Only
    its header is read."""
    where = f"{path}: array {key!r}"
    with _member_read_errors(where), archive.open(info) as fp:
        shape, _, dtype = _read_npy_header(fp, where)
    return max(0, min(math.prod(shape) * dtype.itemsize, info.file_size))


def _unreadable_file(path: PathLike, error: OSError) -> DataError:
    """A one-line DataError for a file the OS will not give us (missing, denied, a folder)."""
    if isinstance(error, FileNotFoundError):
        return DataError(f"{path}: cannot read: no such file")
    if isinstance(error, PermissionError):
        return DataError(f"{path}: cannot read: permission denied")
    if isinstance(error, IsADirectoryError):
        return DataError(f"{path}: cannot read: is a directory")
    reason = (error.strerror or str(error) or type(error).__name__).lower()
    return DataError(f"{path}: cannot read: {reason}")


def _read_member(
    path: PathLike, archive: zipfile.ZipFile, info: zipfile.ZipInfo, key: str
) -> np.ndarray:
    """One .npy member; its header is checked against the member's size before reading."""
    where = f"{path}: array {key!r}"
    if not info.filename.endswith(".npy"):
        raise DataError(f"{where} is unreadable (not a .npy member)")
    with _member_read_errors(where), archive.open(info) as fp:
        shape, fortran_order, dtype = _read_npy_header(fp, where)
        offset = fp.tell()
        if dtype.hasobject:
            raise DataError(
                f"{where} holds pickled Python objects, which flinn refuses to load "
                "(unpickling can run code)"
            )
        if dtype.itemsize == 0 or any(d < 0 for d in shape):
            raise DataError(f"{where} has an invalid header (dtype {dtype}, shape {shape})")
        nbytes = math.prod(shape) * dtype.itemsize
        held = info.file_size - offset
        if nbytes > held:
            raise DataError(
                f"{where}: its header claims shape {shape} of {dtype} ({nbytes} bytes) "
                f"but the member holds {max(held, 0)} bytes"
            )
        if nbytes > MAX_ARRAY_BYTES:
            raise DataError(
                f"{where} is {nbytes} bytes, above flinn's limit of {MAX_ARRAY_BYTES} "
                "bytes per array"
            )
        data = _read_exactly(fp, nbytes)
        if len(data) < nbytes:
            raise DataError(
                f"{where} is truncated: its header claims {nbytes} bytes of data, "
                f"the member holds {len(data)}"
            )
        fp.read(1)  # reaching the end makes zipfile check the member's CRC
        array = np.frombuffer(data, dtype=dtype)
        if fortran_order:
            return array.reshape(shape[::-1]).transpose()
        return array.reshape(shape)


def _read_npy_header(fp: IO[bytes], where: str) -> tuple[tuple[int, ...], bool, np.dtype]:
    """The (shape, fortran_order, dtype) of a .npy stream, through numpy's public readers."""
    version = np.lib.format.read_magic(fp)
    if version not in ((1, 0), (2, 0)):
        # Version 3.0 only adds UTF-8 field names of structured dtypes, which no dataset has.
        raise DataError(
            f"{where} uses .npy format version {version[0]}.{version[1]}, not 1.0 or 2.0"
        )
    # The header's length first, to refuse a huge one in our words rather than numpy's.
    start = fp.tell()
    length = int.from_bytes(fp.read(2 if version == (1, 0) else 4), "little")
    if length > _MAX_NPY_HEADER:
        raise DataError(
            f"{where} has a {length}-byte .npy header; flinn reads headers of at most "
            f"{_MAX_NPY_HEADER} bytes"
        )
    fp.seek(start)
    if version == (1, 0):
        return np.lib.format.read_array_header_1_0(fp, max_header_size=_MAX_NPY_HEADER)
    return np.lib.format.read_array_header_2_0(fp, max_header_size=_MAX_NPY_HEADER)


def _read_exactly(fp: IO[bytes], nbytes: int) -> bytearray:
    """Up to ``nbytes`` from ``fp``, in chunks: memory grows only with data actually there."""
    data = bytearray()
    while len(data) < nbytes:
        chunk = fp.read(min(_CHUNK_BYTES, nbytes - len(data)))
        if not chunk:
            break
        data += chunk
    return data


def _one_line(error: BaseException) -> str:
    return " ".join(str(error).split()) or type(error).__name__


def _parse_header(path: PathLike, array: np.ndarray | None) -> dict[str, Any]:
    if array is None:  # a plain x/u/dt archive from another tool
        return {}
    if array.dtype.kind != "U" or array.size != 1:
        raise DataError(f"{path}: metadata must be a JSON string, got {array.dtype} {array.shape}")
    try:
        header = json.loads(array.reshape(()).item())
    except json.JSONDecodeError as error:
        raise DataError(f"{path}: metadata is not valid JSON ({error})") from None
    except RecursionError:
        raise DataError(f"{path}: metadata is JSON nested too deeply to read") from None
    if not isinstance(header, dict) or header.get("format") != FORMAT:
        raise DataError(f"{path}: metadata is not a {FORMAT} header")
    if header.get("version") != VERSION:
        raise DataError(
            f"{path}: dataset format version {header.get('version')!r} is not supported "
            f"(this flinn reads version {VERSION})"
        )
    return header


def _unflatten(
    x: np.ndarray, u: np.ndarray, lengths: np.ndarray
) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Split the stacked arrays of a ragged .npz back into trajectories."""
    if lengths.ndim != 1 or lengths.dtype.kind not in "iu" or np.any(lengths < 0):
        # Shape and dtype, not the values: an array's str spans lines and can be huge.
        raise DataError(
            f"lengths must be non-negative integers of shape (N,), got {lengths.dtype} "
            f"of shape {lengths.shape}" + (" with negative entries" if lengths.ndim == 1 else "")
        )
    total = sum(int(k) for k in lengths)  # Python ints: an int64 sum could wrap around
    if x.ndim != 2 or u.ndim not in (1, 2) or len(x) != total or len(u) != total:
        raise DataError(
            f"a ragged dataset needs x of shape ({total}, n) and u of shape ({total},) "
            f"(or ({total}, m) for m >= 2 inputs; the sum of lengths), got {x.shape} and "
            f"{u.shape}"
        )
    cuts = np.cumsum(lengths)[:-1]
    return np.split(x, cuts), np.split(u, cuts)


# ----- .csv ---------------------------------------------------------------------------------


def write_csv(
    path: PathLike,
    state_names: Sequence[str],
    trajectories: Iterable[tuple[np.ndarray, np.ndarray, np.ndarray]],
    m: int = 1,
) -> None:
    """Write columns ``trajectory,t,<state names>,u`` atomically, one row per sample.

    ``trajectories`` yields, per trajectory, times (K+1,) s, states (K+1, n) and inputs
    (K+1,), or (K+1, m) for ``m >= 2`` inputs, whose columns are then ``u1, ..., um``;
    floats are written exactly.
    """
    inputs = input_columns(m)
    for name in state_names:
        if name in inputs:
            raise DataError(
                f"state name {name!r} cannot be a CSV column: it names an input column "
                f"({', '.join(inputs)})"
            )
        # csv quotes "\n" but not a lone "\r", and a reader strips header cells: such names
        # would not read back as written.
        if name in _CSV_RESERVED or name != name.strip() or not name.isprintable():
            raise DataError(
                f"state name {name!r} cannot be a CSV column: it is reserved "
                f"({', '.join(_CSV_RESERVED)}), has surrounding whitespace or unprintable "
                "characters"
            )

    def write_rows(f: IO[str]) -> None:
        writer = csv.writer(f, lineterminator="\n")
        writer.writerow(["trajectory", "t", *state_names, *inputs])
        for i, (times, x, u) in enumerate(trajectories):
            # repr of a Python float is the shortest string that reads back exactly.
            block = np.column_stack([times, x, u]).tolist()
            writer.writerows([i, *map(repr, row)] for row in block)

    if _is_gzip(path):
        atomic_write(path, lambda tmp: _write_gzip_text(tmp, write_rows))
    else:
        atomic_write(path, lambda tmp: _write_file(tmp, "w", write_rows))


def input_columns(m: int) -> tuple[str, ...]:
    """The CSV input columns for ``m`` inputs: ``("u",)`` for one, ``("u1", ..., "um")``."""
    if isinstance(m, bool) or not isinstance(m, int) or m < 1:
        raise DataError(f"m must be a positive number of inputs, got {m!r}")
    return ("u",) if m == 1 else tuple(f"u{j + 1}" for j in range(m))


def read_csv(path: PathLike) -> FileContents:
    """Read columns ``trajectory,t,<states>,u`` (header required): one list entry per label.

    The input columns are ``u`` (one input; its arrays are (K_i+1,)) or, without a ``u``
    column, ``u1, u2, ..., um`` in this order (``m >= 2``; arrays (K_i+1, m)). ``dt`` is the
    common step of ``t`` (see :data:`CSV_DT_RTOL`); the state names are the columns between
    ``t`` and the first input column. Error messages name ``Path(path)``.
    """
    try:
        return _parse_csv(Path(path))
    except OSError as error:
        raise _unreadable_file(path, error) from None
    except UnicodeDecodeError:
        raise DataError(f"{path}: not a UTF-8 text file") from None
    except csv.Error as error:
        raise DataError(f"{path}: not a readable CSV file ({error})") from None
    except (EOFError, zlib.error) as error:  # a truncated or damaged .gz
        raise DataError(f"{path}: not a readable gzip file ({_one_line(error)})") from None


def _parse_csv(path: Path) -> FileContents:
    with _open_text(path, "r", "utf-8-sig") as f:
        rows = [(line, row) for line, row in enumerate(csv.reader(f), start=1) if row]
    if not rows:
        raise DataError(f"{path}: file is empty (expected a header trajectory,t,<states>,u)")
    header = [cell.strip() for cell in rows[0][1]]
    several = "u" not in header and "u1" in header
    label_col, t_col, first, last = _header_columns(path, header, "u1" if several else "u")
    numeric = list(range(t_col, last + 1))  # t, states..., inputs...
    return _parse_rows(path, rows, header, label_col, numeric, last - first + 1)


def _header_columns(path: Path, header: list[str], first_input: str) -> tuple[int, int, int, int]:
    """The columns of ``trajectory``, ``t`` and the first and last inputs of a header
    ``trajectory,t,<states>,u`` (``first_input`` ``"u"``) or ``trajectory,t,<states>,u1,...,um``
    (``"u1"``, ``m >= 2``); a DataError names the first thing out of place."""
    several = first_input == "u1"
    layout = "trajectory,t,<states>,u1,...,um" if several else "trajectory,t,<states>,u"
    reserved = ("trajectory", "t", first_input)
    for column in reserved:
        if header.count(column) != 1:
            problem = "missing" if column not in header else "repeated"
            raise DataError(
                f"{path}: column {column!r} is {problem} in the header {_quote(','.join(header))}; "
                f"expected {layout}"
            )
    label_col, t_col, first = (header.index(c) for c in reserved)
    last = first
    while several and last + 1 < len(header) and header[last + 1] == f"u{last - first + 2}":
        last += 1
    if first <= t_col + 1:
        raise DataError(f"{path}: no state columns between 't' and {first_input!r} in the header")
    if t_col < label_col < first:
        raise DataError(
            f"{path}: column 'trajectory' is among the state columns (t to {first_input})"
        )
    for col, name in enumerate(header):
        if col == label_col or t_col <= col <= last:
            continue
        if several and col > last and _INPUT_COLUMN.fullmatch(name):
            raise DataError(
                f"{path}: input column {_quote(name)} is out of order: the inputs must be "
                f"u1..um in order and together, found u1..u{last - first + 1} then {_quote(name)}"
            )
        place = f"after {header[last]!r}" if col > last else "before 't'"
        raise DataError(
            f"{path}: column {_quote(name)} {place} is not part of the layout {layout}; remove it"
        )
    if several and last == first:
        raise DataError(
            f"{path}: one input column is named 'u', not 'u1' (input columns u1..um are for "
            "m >= 2 inputs)"
        )
    return label_col, t_col, first, last


def _parse_rows(
    path: Path, rows: list, header: list[str], label_col: int, numeric: list[int], m: int
) -> FileContents:
    """The data rows of a CSV whose header is checked: ``numeric`` holds the columns
    ``t, states..., inputs...`` (the last ``m`` are inputs)."""
    if len(rows) == 1:
        raise DataError(f"{path}: has a header but no data rows")

    labels: list[str] = []
    values = np.empty((len(rows) - 1, len(numeric)))
    for r, (line, row) in enumerate(rows[1:]):
        if len(row) != len(header):
            raise DataError(
                f"{path}: line {line} has {len(row)} fields but the header has {len(header)}"
            )
        labels.append(row[label_col].strip())
        try:
            values[r] = [_plain_float(row[col]) for col in numeric]
        except ValueError:
            col = next(col for col in numeric if not _is_float(row[col]))
            raise DataError(
                f"{path}: line {line}, column {_quote(header[col])}: {_quote(row[col])} "
                "is not a number"
            ) from None
    bad = np.argwhere(~np.isfinite(values))
    if bad.size:
        r, c = bad[0]
        raise DataError(
            f"{path}: line {rows[r + 1][0]}, column {_quote(header[numeric[c]])}: "
            f"{values[r, c]} is not finite"
        )
    # States and inputs are learned in float32: a larger magnitude would turn into inf there.
    bad = np.argwhere(np.abs(values[:, 1:]) > FLOAT32_MAX)
    if bad.size:
        r, c = bad[0]
        raise DataError(
            f"{path}: line {rows[r + 1][0]}, column {_quote(header[numeric[c + 1]])}: "
            f"{values[r, c + 1]:g} is beyond float32's range (|value| <= {FLOAT32_MAX:g})"
        )

    lines = [line for line, _ in rows[1:]]
    starts = [0] + [r for r in range(1, len(labels)) if labels[r] != labels[r - 1]]
    bounds = list(zip(starts, starts[1:] + [len(labels)], strict=True))
    seen: set[str] = set()
    for start, _ in bounds:  # first: interleaved rows would look like one-sample trajectories
        label = labels[start]
        if label in seen:
            raise DataError(
                f"{path}: rows of trajectory {label!r} are not contiguous (again at line "
                f"{lines[start]}): sort the file by trajectory, then t"
            )
        seen.add(label)
    for start, stop in bounds:
        label = labels[start]
        if stop - start < 2:
            raise DataError(
                f"{path}: trajectory {label!r} has 1 sample (line {lines[start]}); "
                "at least 2 are needed"
            )
    inputs = -1 if m == 1 else slice(-m, None)  # one input: (K_i+1,), as it always was
    return FileContents(
        [values[a:b, 1:-m] for a, b in bounds],
        [values[a:b, inputs] for a, b in bounds],
        dt=_infer_dt(path, values[:, 0], bounds, labels, lines),
        state_names=[header[col] for col in numeric[1:-m]],
    )


def _quote(text: str) -> str:
    """``repr(text)``, shortened: a CSV cell or header can be as long as a whole file."""
    quoted = repr(text)
    return quoted if len(quoted) <= _MAX_QUOTE else f"{quoted[: _MAX_QUOTE - 4]}...{quoted[-1]}"


def _plain_float(text: str) -> float:
    """``float(text)`` for a plain ASCII decimal (``-1.5e-3``, also ``nan`` and ``inf``),
    ValueError for anything else Python would also read: ``1_000``, non-ASCII digits."""
    if not text.isascii() or "_" in text:
        raise ValueError(text)
    return float(text)


def _is_float(text: str) -> bool:
    try:
        _plain_float(text)
    except ValueError:
        return False
    return True


def _infer_dt(
    path: Path, t: np.ndarray, bounds: list[tuple[int, int]], labels: list[str], lines: list[int]
) -> float:
    """The common time step of every trajectory's t column (relative tolerance 1e-6)."""
    a, b = bounds[0]
    if t[a] == 0.0:
        # A grid k * dt written from float64 has t[1] == dt exactly: keep round trips exact.
        step = float(t[a + 1])
    else:
        spans = sum(t[b - 1] - t[a] for a, b in bounds)
        step = float(spans / sum(b - a - 1 for a, b in bounds))
    for a, b in bounds:
        steps = np.diff(t[a:b])
        bad = np.flatnonzero(~(np.abs(steps - step) <= CSV_DT_RTOL * abs(step)))
        if bad.size:
            r = a + int(bad[0]) + 1
            kind = "is not increasing" if steps[bad[0]] <= 0 else "is not evenly spaced"
            raise DataError(
                f"{path}: t {kind}: step {steps[bad[0]]:g} s at line {lines[r]} (trajectory "
                f"{labels[r]!r}) differs from the sampling period {step:g} s by more than "
                f"{CSV_DT_RTOL:g} relative"
            )
    if not step > 0:
        raise DataError(f"{path}: t is not increasing (step {step:g} s)")
    return step
