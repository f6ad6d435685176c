"""Property tests of the .npz and .csv loaders: any file loads exactly or fails in one line.

Generated datasets (dense and ragged, odd floats, odd names) must survive save -> load
bit for bit. Corrupted files (random bytes, truncations, wrong keys and dtypes, pickled
objects, NaN/inf and float32 overflow, headers that lie about their shapes) must either load
into a dataset that itself round-trips, or raise a :class:`FlinnError` whose message is one
line. Nothing may ever be unpickled.
"""

from __future__ import annotations

import io
import json
import tempfile
import warnings
import zipfile
from collections.abc import Callable
from contextlib import contextmanager
from pathlib import Path
from unittest import mock

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from flinn.data import Dataset
from flinn.dataset_files import FLOAT32_MAX, FORMAT, VERSION
from flinn.errors import FlinnError

SETTINGS = settings(
    max_examples=100,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)

# ----- generated datasets -------------------------------------------------------------------

ODD_FLOATS = st.one_of(
    st.floats(min_value=-FLOAT32_MAX, max_value=FLOAT32_MAX),
    st.sampled_from(
        [0.0, -0.0, 5e-324, -5e-324, 2.2e-308, 1 / 3, 0.1, 1e38, FLOAT32_MAX, -FLOAT32_MAX]
    ),
)
DTS = st.one_of(
    st.floats(min_value=1e-9, max_value=1e6, exclude_min=False),
    st.sampled_from([1 / 3, 0.1, 0.001, 1e-3 / 3, 2.0**-20, 7.0]),
)
NAMES = st.text(st.characters(), min_size=1, max_size=6)
JSON_VALUES = st.recursive(
    st.none()
    | st.booleans()
    | st.integers()
    | st.floats(allow_nan=False, allow_infinity=False)
    | st.text(max_size=4),
    lambda inner: st.lists(inner, max_size=3) | st.dictionaries(st.text(max_size=3), inner),
    max_leaves=6,
)


@st.composite
def datasets(draw: st.DrawFn) -> Dataset:
    n = draw(st.integers(1, 4))
    count = draw(st.integers(1, 4))
    if draw(st.booleans()):  # ragged
        lengths = draw(st.lists(st.integers(2, 6), min_size=count, max_size=count))
    else:
        lengths = [draw(st.integers(2, 6))] * count
    xs = [draw(arrays(np.float64, (k, n), elements=ODD_FLOATS)) for k in lengths]
    us = [draw(arrays(np.float64, (k,), elements=ODD_FLOATS)) for k in lengths]
    dense = len(set(lengths)) == 1 and draw(st.booleans())
    return Dataset(
        np.stack(xs) if dense else xs,
        np.stack(us) if dense else us,
        dt=draw(DTS),
        system=draw(st.none() | st.text(max_size=5)),
        state_names=draw(st.lists(NAMES, min_size=n, max_size=n, unique=True)),
        metadata=draw(st.dictionaries(st.text(max_size=4), JSON_VALUES, max_size=3)),
    )


def assert_identical(a: Dataset, b: Dataset, *, everything: bool) -> None:
    """Bit-identical arrays, same dt and names; system and metadata too for an .npz."""
    assert a.lengths.tolist() == b.lengths.tolist()
    for ta, tb in zip(a, b, strict=True):
        assert ta.x.tobytes() == tb.x.tobytes()
        assert ta.u.tobytes() == tb.u.tobytes()
    assert a.dt == b.dt
    assert a.state_names == b.state_names
    if everything:
        assert a.system == b.system
        assert a.metadata == b.metadata


def assert_one_line(error: FlinnError) -> None:
    message = str(error)
    assert message and "\n" not in message and "\r" not in message, repr(message)


@contextmanager
def no_unpickling():
    """Any attempt to unpickle fails the test (and would be caught as no FlinnError)."""

    def refuse(*args: object, **kwargs: object) -> None:
        raise AssertionError("a loader tried to unpickle")

    with (
        mock.patch("pickle.load", refuse),
        mock.patch("pickle.loads", refuse),
        mock.patch("pickle.Unpickler", refuse),
    ):
        yield


def load_or_refuse(path: Path) -> Dataset | None:
    """The loaded dataset, or None after checking the FlinnError is one line."""
    try:
        with no_unpickling():
            return Dataset.load(path)
    except FlinnError as error:
        assert_one_line(error)
        return None


def check_loaded(ds: Dataset, folder: Path) -> None:
    """What loads is sane, and round-trips itself through both formats."""
    for t in ds:
        assert np.all(np.abs(t.x) <= FLOAT32_MAX) and np.all(np.abs(t.u) <= FLOAT32_MAX)
    for suffix in (".npz", ".csv"):
        again = folder / f"again{suffix}"
        try:
            ds.save(again)
        except FlinnError as error:  # only names a CSV header cannot hold
            assert suffix == ".csv" and "cannot be a CSV column" in str(error)
            assert_one_line(error)
            continue
        assert_identical(ds, Dataset.load(again), everything=suffix == ".npz")


@SETTINGS
@given(ds=datasets(), suffix=st.sampled_from([".npz", ".csv"]))
def test_generated_datasets_round_trip_exactly(ds, suffix):
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / f"data{suffix}"
        try:
            ds.save(path)
        except FlinnError as error:
            assert suffix == ".csv" and "cannot be a CSV column" in str(error)
            assert_one_line(error)
            return
        with no_unpickling():
            back = Dataset.load(path)
        assert_identical(ds, back, everything=suffix == ".npz")


# ----- corrupted .npz files -----------------------------------------------------------------


def npy(array: np.ndarray) -> bytes:
    buf = io.BytesIO()
    np.save(buf, array, allow_pickle=True)  # object arrays are pickled, as an attacker would
    return buf.getvalue()


def npy_header(shape: tuple[int, ...], descr: str = "<f8", version: int = 1) -> bytes:
    buf = io.BytesIO()
    header = {"descr": descr, "fortran_order": False, "shape": shape}
    write = np.lib.format.write_array_header_1_0 if version == 1 else None
    if write is None:
        np.lib.format.write_array_header_2_0(buf, header)
    else:
        write(buf, header)
    return buf.getvalue()


def npz_members(ds: Dataset) -> dict[str, bytes]:
    """The members a saved ``ds`` holds, as .npy bytes keyed by member name."""
    buf = io.BytesIO()
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "d.npz"
        ds.save(path)
        buf.write(path.read_bytes())
    with zipfile.ZipFile(buf) as z:
        return {name: z.read(name) for name in z.namelist()}


def zip_members(members: list[tuple[str, bytes]], compress: bool) -> bytes:
    buf = io.BytesIO()
    method = zipfile.ZIP_DEFLATED if compress else zipfile.ZIP_STORED
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # duplicate names are one of the corruptions
        with zipfile.ZipFile(buf, "w", compression=method) as z:
            for name, data in members:
                z.writestr(name, data)
    return buf.getvalue()


def header_json(**fields: object) -> bytes:
    base = {"format": FORMAT, "version": VERSION, "system": None, "state_names": None}
    return npy(np.array(json.dumps({**base, "metadata": {}, **fields})))


BAD_VALUES: list[Callable[[np.ndarray], np.ndarray]] = [
    lambda a: a.astype(np.int32),
    lambda a: a.astype(np.float16),
    lambda a: a.astype(">f8"),
    lambda a: np.asfortranarray(a),
    lambda a: a.astype(np.complex128),
    lambda a: a.astype(bool),
    lambda a: a.astype("U3"),
    lambda a: a.astype("S2"),
    lambda a: a.astype("datetime64[ns]"),
    lambda a: a.astype("timedelta64[s]"),
    lambda a: np.zeros(a.shape, dtype=[("a", "<f8")]),
    lambda a: a.astype(object),
    lambda a: np.where(np.arange(a.size).reshape(a.shape) == 0, np.nan, a),
    lambda a: np.where(np.arange(a.size).reshape(a.shape) == a.size - 1, -np.inf, a),
    lambda a: np.where(np.arange(a.size).reshape(a.shape) == 0, 1e300, a),
    lambda a: a.reshape(-1),
    lambda a: a[..., None],
    lambda a: a.reshape(-1)[:0],
    lambda a: np.array(a.ravel()[0]),
]

NPZ_MUTATIONS = [
    "drop",
    "rename",
    "bad_values",
    "dt",
    "lengths",
    "metadata",
    "lying_header",
    "huge_header",
    "npy_version",
    "not_npy",
    "duplicate",
    "random_member",
]


@st.composite
def corrupted_npz(draw: st.DrawFn) -> bytes:
    members = list(npz_members(draw(datasets())).items())
    saved = set(members)  # members as flinn wrote them, which np.load may read

    def put(name: str, data: bytes) -> None:  # replace, so the archive keeps unique names
        members[:] = [m for m in members if m[0] != name] + [(name, data)]

    for mutation in draw(st.lists(st.sampled_from(NPZ_MUTATIONS), min_size=1, max_size=3)):
        index = draw(st.integers(0, len(members) - 1)) if members else None
        name = members[index][0] if members else "x.npy"
        if mutation == "drop" and members:
            members.pop(index)
        elif mutation == "rename" and members:
            new = draw(st.sampled_from(["x", "u", "dt", "lengths", "metadata", "X", "other"]))
            data = members.pop(index)[1]
            put(new + draw(st.sampled_from([".npy", ""])), data)
        elif mutation == "bad_values" and members and members[index] in saved:
            array = np.load(io.BytesIO(members[index][1]), allow_pickle=False)
            if array.dtype.kind == "f" and array.size:
                change = draw(st.sampled_from(BAD_VALUES))
                with np.errstate(all="ignore"), warnings.catch_warnings():
                    warnings.simplefilter("ignore")  # casts of inf or nan to int warn
                    members[index] = (name, npy(change(array)))
        elif mutation == "dt":
            value = draw(
                st.sampled_from(
                    [np.array([0.1, 0.2]), np.array("0.1"), np.array(-1.0), np.array(0.0),
                     np.array(np.nan), np.array(np.inf), np.array(3), np.array(True),
                     np.array(1e308), np.array(5e-324), np.array(1 + 2j),
                     np.array(5, dtype="datetime64[ns]"), np.zeros((0,))]
                )
            )  # fmt: skip
            put("dt.npy", npy(value))
        elif mutation == "lengths":
            value = draw(
                st.sampled_from(
                    [np.array([-1, 3]), np.array([2.0, 2.0]), np.array([[2, 2], [2, 2]]),
                     np.array([2**62] * 4), np.array([], dtype=np.int64),
                     np.array([2, 3], dtype=np.uint8), np.array([1, 1, 1, 1])]
                )
            )  # fmt: skip
            put("lengths.npy", npy(value))
        elif mutation == "metadata":
            value = draw(
                st.sampled_from(
                    [npy(np.array("not json")), npy(np.array(json.dumps([1, 2]))),
                     npy(np.array("[" * 5000 + "]" * 5000)), npy(np.array(["a", "b"])),
                     npy(np.array(7.0)), header_json(version=2), header_json(format="x"),
                     header_json(state_names=5), header_json(state_names={"a": 1}),
                     header_json(state_names=["a"] * 9), header_json(state_names=[1, None]),
                     header_json(system=3), header_json(metadata=[1]),
                     header_json(metadata={"a": float("nan")})]
                )
            )  # fmt: skip
            put("metadata.npy", value)
        elif mutation == "lying_header":
            shape = draw(
                st.sampled_from([(10**6, 10**6), (2**40,), (1, 2**62, 1), (-1, 2, 1), (2**31,)])
            )
            descr = draw(st.sampled_from(["<f8", "|O", "<U100000", "|V0", "<f8x"]))
            data = draw(st.binary(max_size=64))
            try:
                header = npy_header(shape, descr, draw(st.sampled_from([1, 2])))
            except ValueError:  # numpy will not even write that header
                continue
            put(name, header + data)
        elif mutation == "huge_header":
            size = draw(st.sampled_from([20_000, 70_000]))
            header = b"{'descr': '<f8', 'fortran_order': False, 'shape': (1,), }"
            header = header.ljust(size, b" ") + b"\n"
            put(name, b"\x93NUMPY\x02\x00" + len(header).to_bytes(4, "little") + header)
        elif mutation == "npy_version" and members:
            data = bytearray(members[index][1])
            data[6:8] = bytes(draw(st.sampled_from([(3, 0), (0, 0), (9, 9), (1, 1)])))
            members[index] = (name, bytes(data))
        elif mutation == "not_npy":
            put(draw(st.sampled_from(["x", "notes.txt", "a/"])), b"hello")
        elif mutation == "duplicate" and members:
            members.append(members[index])
        elif mutation == "random_member":
            put(name, draw(st.binary(max_size=200)))
    blob = zip_members(members, compress=draw(st.booleans()))
    # Mostly whole archives, so that the member-level corruptions reach the validation.
    damage = draw(st.sampled_from(["none"] * 5 + ["truncate", "overwrite", "prefix", "random"]))
    if damage == "truncate":
        blob = blob[: draw(st.integers(0, len(blob)))]
    elif damage == "overwrite" and blob:
        data = bytearray(blob)
        for _ in range(draw(st.integers(1, 8))):
            data[draw(st.integers(0, len(data) - 1))] = draw(st.integers(0, 255))
        blob = bytes(data)
    elif damage == "prefix":
        blob = draw(st.binary(max_size=40)) + blob
    elif damage == "random":
        blob = draw(st.sampled_from([b"", b"\x93NUMPY", b"PK\x05\x06"])) + draw(st.binary())
    return blob


@SETTINGS
@given(blob=corrupted_npz())
def test_corrupted_npz_loads_exactly_or_fails_in_one_line(blob):
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "data.npz"
        path.write_bytes(blob)
        ds = load_or_refuse(path)
        if ds is not None:
            check_loaded(ds, Path(folder))


# ----- corrupted .csv files -----------------------------------------------------------------

CELLS = st.one_of(
    st.sampled_from(
        ["nan", "inf", "-inf", "1e300", "-1e39", "3.4028235e38", "1e-400", "0x10", "1_000",
         "", " ", "abc", "1,2", '"', "\x00", "\r", "\n", "1e", "--1", "+5", "١٢"]
    ),
    st.text(max_size=6),
    st.floats().map(repr),
)  # fmt: skip


@st.composite
def corrupted_csv(draw: st.DrawFn) -> bytes:
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "d.csv"
        ds = draw(datasets())
        names = [f"s{j}" for j in range(ds.n)] if draw(st.booleans()) else ds.state_names
        try:
            Dataset([t.x for t in ds], [t.u for t in ds], ds.dt, state_names=names).save(path)
        except FlinnError:
            Dataset([t.x for t in ds], [t.u for t in ds], ds.dt).save(path)
        lines = path.read_text(encoding="utf-8").split("\n")
    for _ in range(draw(st.integers(1, 4))):
        row = draw(st.integers(0, len(lines) - 1))
        cells = lines[row].split(",")
        kind = draw(
            st.sampled_from(["cell", "add_column", "drop_cell", "dup_line", "drop_line", "line"])
        )
        if kind == "cell":
            cells[draw(st.integers(0, len(cells) - 1))] = draw(CELLS)
        elif kind == "add_column":
            cells.insert(draw(st.integers(0, len(cells))), draw(CELLS))
        elif kind == "drop_cell" and len(cells) > 1:
            cells.pop(draw(st.integers(0, len(cells) - 1)))
        elif kind == "dup_line":
            lines.insert(row, lines[row])
        elif kind == "drop_line":
            lines.pop(row)
            continue
        elif kind == "line":
            lines.insert(row, draw(st.text(max_size=30)))
            continue
        lines[row] = ",".join(cells)
    text = draw(st.sampled_from(["\n", "\r\n"])).join(lines)
    blob = text.encode("utf-8", "surrogatepass")
    damage = draw(st.sampled_from(["none", "none", "bom", "truncate", "bytes", "random"]))
    if damage == "bom":
        blob = b"\xef\xbb\xbf" + blob
    elif damage == "truncate":
        blob = blob[: draw(st.integers(0, len(blob)))]
    elif damage == "bytes":
        blob = blob + draw(st.binary(min_size=1, max_size=8))
    elif damage == "random":
        blob = draw(st.binary(max_size=300))
    return blob


@SETTINGS
@given(blob=corrupted_csv())
def test_corrupted_csv_loads_exactly_or_fails_in_one_line(blob):
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "data.csv"
        path.write_bytes(blob)
        ds = load_or_refuse(path)
        if ds is not None:
            check_loaded(ds, Path(folder))
