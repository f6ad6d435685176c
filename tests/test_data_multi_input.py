"""Datasets with m >= 2 inputs: u (K+1, m) per trajectory, files with u (N, K+1, m) and
CSV columns u1..um. The m = 1 layout is pinned by tests/models/test_single_input_golden.py."""

from __future__ import annotations

import io
import zipfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from flinn.data import Dataset
from flinn.dataset_files import FLOAT32_MAX, input_columns
from flinn.errors import DataError, FlinnError


def dense(m: int = 2, n: int = 3, count: int = 2, length: int = 5, seed: int = 0) -> Dataset:
    rng = np.random.default_rng(seed)
    return Dataset(
        rng.normal(size=(count, length, n)),
        rng.normal(size=(count, length, m)) / 3.0,
        dt=0.01,
        system="arm",
        metadata={"made": "here"},
    )


def ragged(m: int = 2) -> Dataset:
    rng = np.random.default_rng(1)
    lengths = (4, 7, 2)
    return Dataset(
        [rng.normal(size=(k, 2)) for k in lengths],
        [rng.normal(size=(k, m)) for k in lengths],
        dt=1 / 3,
        state_names=("q", "w"),
    )


def same(a: Dataset, b: Dataset) -> None:
    assert a.m == b.m and a.n == b.n and a.dt == b.dt and a.state_names == b.state_names
    assert a.lengths.tolist() == b.lengths.tolist()
    for ta, tb in zip(a, b, strict=True):
        assert ta.u.shape == tb.u.shape
        assert ta.x.tobytes() == tb.x.tobytes() and ta.u.tobytes() == tb.u.tobytes()


# -- the dataset -----------------------------------------------------------------------------


@pytest.mark.parametrize("m", [2, 3])
def test_shapes_and_m(m: int) -> None:
    ds = dense(m)
    assert ds.m == m
    assert ds.u.shape == (2, 5, m) and ds.x.shape == (2, 5, 3)
    assert ds.trajectory(1).u.shape == (5, m)
    assert not ds.u.flags.writeable
    assert f"inputs={m}" in repr(ds)
    assert f"inputs:       {', '.join(input_columns(m))}" in ds.summary()
    assert [t.u.shape for t in ragged(m)] == [(4, m), (7, m), (2, m)]


def test_single_input_is_m_1_and_unchanged() -> None:
    ds = Dataset(np.zeros((2, 4, 2)), np.zeros((2, 4)), dt=0.1)
    assert ds.m == 1 and ds.u.shape == (2, 4) and ds.trajectory(0).u.shape == (4,)
    assert "inputs" not in repr(ds) and "inputs" not in ds.summary()


def test_subset_split_and_concatenate_keep_the_inputs() -> None:
    ds = dense(2, count=4)
    part = ds.subset([3, 0])
    np.testing.assert_array_equal(part.u, ds.u[[3, 0]])  # exact
    train, val = ds.split(0.5, seed=0)
    assert train.m == val.m == 2
    both = train.concatenate(val)
    assert both.u.shape == (4, 5, 2)
    single = Dataset(np.zeros((1, 5, 3)), np.zeros((1, 5)), dt=0.01, system="arm")
    with pytest.raises(DataError, match="2 and 1 inputs"):
        ds.concatenate(single)


@pytest.mark.parametrize(
    ("u", "match"),
    [
        (np.zeros((2, 5, 1)), r"u has a trailing axis of 1 input\(s\): store one input as"),
        (np.zeros((2, 5, 0)), r"trailing axis of 0 input\(s\)"),
        ([np.zeros((5, 1))] * 2, "trailing axis of 1 input"),
        ([np.zeros((5, 2)), np.zeros((5, 3))], r"u\[1\] has 3 inputs but u\[0\] has 2"),
        ([np.zeros((5, 2)), np.zeros(5)], r"u\[1\] must have shape \(K\+1, m\), got shape"),
        (np.zeros((2, 4, 2)), "trajectory 0: x has 5 samples but u has 4"),
        (np.zeros((2, 5, 2, 1)), r"u must have shape \(N, K\+1\)"),
    ],
)
def test_malformed_inputs_name_the_problem(u, match: str) -> None:
    with pytest.raises(DataError, match=match):
        Dataset(np.zeros((2, 5, 3)), u, dt=0.1)


def test_bad_input_value_names_the_input_column() -> None:
    u = np.zeros((2, 5, 3))
    u[1, 2, 2] = np.inf
    with pytest.raises(DataError, match=r"u has a non-finite value \(inf\) at trajectory 1, "):
        Dataset(np.zeros((2, 5, 2)), u, dt=0.1)
    u[1, 2, 2] = 1e39
    with pytest.raises(DataError, match=r"sample 2, input 'u3'"):
        Dataset(np.zeros((2, 5, 2)), u, dt=0.1)


def test_check_compatible_checks_the_number_of_inputs() -> None:
    ds = dense(3)
    ds.check_compatible(n=3, m=3)
    with pytest.raises(DataError, match=r"dataset has 3 input\(s\) but the model expects 2"):
        ds.check_compatible(n=3, m=2)
    single = Dataset(np.zeros((1, 3, 3)), np.zeros((1, 3)), dt=0.1)
    single.check_compatible(m=1)
    with pytest.raises(DataError, match=r"dataset has 1 input\(s\) but the model expects 2"):
        single.check_compatible(m=2)


# -- files -----------------------------------------------------------------------------------


@pytest.mark.parametrize("m", [2, 3])
@pytest.mark.parametrize("suffix", [".npz", ".csv"])
@pytest.mark.parametrize("make", [dense, ragged])
def test_files_round_trip_exactly(tmp_path: Path, m: int, suffix: str, make) -> None:
    ds = make(m)
    ds.save(tmp_path / f"d{suffix}")
    again = Dataset.load(tmp_path / f"d{suffix}")
    same(ds, again)
    if suffix == ".npz":
        assert again.system == ds.system and again.metadata == ds.metadata
        with np.load(tmp_path / "d.npz") as z:  # the key stays "u"
            assert "u" in z.files
            expected = (2, 5, m) if ds.is_dense else (int(ds.lengths.sum()), m)
            assert z["u"].shape == expected


def test_csv_has_columns_u1_to_um(tmp_path: Path) -> None:
    dense(3).save(tmp_path / "d.csv")
    header = (tmp_path / "d.csv").read_text().splitlines()[0]
    assert header == "trajectory,t,x1,x2,x3,u1,u2,u3"
    Dataset(np.zeros((1, 2, 2)), np.zeros((1, 2)), dt=0.1).save(tmp_path / "s.csv")
    assert (tmp_path / "s.csv").read_text().splitlines()[0] == "trajectory,t,x1,x2,u"


def test_csv_with_the_label_last_and_given_m(tmp_path: Path) -> None:
    path = tmp_path / "d.csv"
    path.write_text("t,a,b,u1,u2,trajectory\n0,1,2,3,4,r\n0.5,5,6,7,8,r\n")
    ds = Dataset.from_csv(path, m=2)
    assert ds.state_names == ("a", "b") and ds.m == 2
    np.testing.assert_array_equal(ds.u, [[[3.0, 4.0], [7.0, 8.0]]])
    np.testing.assert_array_equal(ds.x, [[[1.0, 2.0], [5.0, 6.0]]])


def test_csv_input_count_against_the_system(tmp_path: Path) -> None:
    path = tmp_path / "d.csv"
    dense(3).save(path)
    with pytest.raises(DataError, match=r"d\.csv: 3 input columns but the system has 2"):
        Dataset.from_csv(path, m=2)
    Dataset(np.zeros((1, 2, 2)), np.zeros((1, 2)), dt=0.1).save(path)
    with pytest.raises(DataError, match=r"d\.csv: 1 input column but the system has 2"):
        Dataset.from_csv(path, m=2)


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("trajectory,t,x1,u1\n0,0,1,1\n0,1,1,1\n", "one input column is named 'u', not 'u1'"),
        ("trajectory,t,x1,u1,u3\n0,0,1,1,1\n", "input column 'u3' is out of order"),
        ("trajectory,t,x1,u2,u1\n0,0,1,1,1\n", "one input column is named 'u'"),
        ("trajectory,t,x1,u1,u2,note\n0,0,1,1,1,1\n", "column 'note' after 'u2' is not part"),
        ("trajectory,t,u1,u2\n0,0,1,1\n", "no state columns between 't' and 'u1'"),
        ("trajectory,t,x1,u1,u2,u1\n0,0,1,1,1,1\n", "column 'u1' is repeated"),
        ("trajectory,x1,u1,u2\n0,1,1,1\n", "column 't' is missing"),
        ("t,x1,trajectory,x2,u1,u2\n0,1,0,1,1,1\n", "'trajectory' is among the state columns"),
        ("x0,trajectory,t,x1,u1,u2\n0,0,0,1,1,1\n", "column 'x0' before 't' is not part"),
        ("trajectory,t,x1,u1,u2\n0,0,1,1\n", "line 2 has 4 fields but the header has 5"),
        ("trajectory,t,x1,u1,u2\n0,0,1,1,x\n0,1,1,1,1\n", "line 2, column 'u2': 'x' is not a"),
        ("trajectory,t,x1,u1,u2\n0,0,1,1,1e39\n0,1,1,1,1\n", "column 'u2': 1e\\+39 is beyond"),
        ("trajectory,t,x1,u1,u2\n0,0,1,1,nan\n0,1,1,1,1\n", "column 'u2': nan is not finite"),
        ("trajectory,t,x1,u1,u2\n0,0,1,1,1\n", "has 1 sample"),
        ("trajectory,t,x1,u1,u2\n", "has a header but no data rows"),
    ],
)
def test_malformed_multi_input_csv_names_the_problem(tmp_path: Path, text: str, match: str):
    path = tmp_path / "bad.csv"
    path.write_text(text)
    with pytest.raises(DataError, match=match) as info:
        Dataset.load(path)
    assert str(info.value).startswith(str(path)) and "\n" not in str(info.value)


def test_state_named_like_an_input_column_is_refused(tmp_path: Path) -> None:
    ds = Dataset(np.zeros((1, 2, 2)), np.zeros((1, 2, 2)), dt=0.1, state_names=("u2", "y"))
    with pytest.raises(DataError, match="state name 'u2' cannot be a CSV column: it names an"):
        ds.save(tmp_path / "d.csv")
    # With one input, "u2" is a state name like any other (as before).
    single = Dataset(np.zeros((1, 2, 2)), np.zeros((1, 2)), dt=0.1, state_names=("u2", "y"))
    single.save(tmp_path / "s.csv")
    assert Dataset.load(tmp_path / "s.csv").state_names == ("u2", "y")


def _npz(path: Path, **members: np.ndarray | bytes) -> Path:
    with zipfile.ZipFile(path, "w") as z:
        for name, value in members.items():
            if isinstance(value, np.ndarray):
                buf = io.BytesIO()
                np.save(buf, value, allow_pickle=False)
                value = buf.getvalue()
            z.writestr(f"{name}.npy", value)
    return path


def test_npz_with_inconsistent_input_arrays(tmp_path: Path) -> None:
    dt = np.array(0.1)
    path = _npz(tmp_path / "a.npz", x=np.zeros((2, 3, 1)), u=np.zeros((2, 3, 1)), dt=dt)
    with pytest.raises(DataError, match=r"a\.npz: u has a trailing axis of 1 input"):
        Dataset.load(path)
    path = _npz(
        tmp_path / "b.npz",
        x=np.zeros((5, 1)),
        u=np.zeros((5, 2, 2)),
        dt=dt,
        lengths=np.array([2, 3]),
    )
    with pytest.raises(DataError, match=r"b\.npz: a ragged dataset needs .* \(or \(5, m\)"):
        Dataset.load(path)


def test_npz_input_header_claiming_a_huge_array_is_refused(tmp_path: Path) -> None:
    buf = io.BytesIO()
    header = {"descr": "<f8", "fortran_order": False, "shape": (3, 2**40, 4)}
    np.lib.format.write_array_header_1_0(buf, header)
    path = _npz(tmp_path / "big.npz", x=np.zeros((3, 2, 1)), u=buf.getvalue(), dt=np.array(0.1))
    with pytest.raises(DataError, match=r"big\.npz: array 'u': its header claims shape"):
        Dataset.load(path)


# -- property: any m, any floats, round trip bit for bit -------------------------------------

ODD_FLOATS = st.one_of(
    st.floats(min_value=-FLOAT32_MAX, max_value=FLOAT32_MAX),
    st.sampled_from([0.0, -0.0, 5e-324, 1 / 3, 0.1, FLOAT32_MAX, -FLOAT32_MAX]),
)


@st.composite
def multi_input_datasets(draw: st.DrawFn) -> Dataset:
    n, m = draw(st.integers(1, 3)), draw(st.integers(2, 4))
    lengths = draw(st.lists(st.integers(2, 5), min_size=1, max_size=3))
    xs = [draw(arrays(np.float64, (k, n), elements=ODD_FLOATS)) for k in lengths]
    us = [draw(arrays(np.float64, (k, m), elements=ODD_FLOATS)) for k in lengths]
    stack = len(set(lengths)) == 1 and draw(st.booleans())
    return Dataset(np.stack(xs) if stack else xs, np.stack(us) if stack else us, dt=0.25)


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(ds=multi_input_datasets(), suffix=st.sampled_from([".npz", ".csv"]))
def test_generated_multi_input_datasets_round_trip(ds: Dataset, suffix: str) -> None:
    import tempfile

    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / f"d{suffix}"
        ds.save(path)
        same(ds, Dataset.load(path))
        # Cutting the file anywhere loads a sane dataset or fails in one line.
        data = path.read_bytes()
        for cut in (len(data) // 3, len(data) - 7):
            path.write_bytes(data[:cut])
            try:
                Dataset.load(path)
            except FlinnError as error:
                assert "\n" not in str(error)
