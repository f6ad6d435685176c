"""Tests for flinn.data: validation, subsets, and exact .npz/.csv round trips."""

from __future__ import annotations

import io
import json
import os
import re
import zipfile
from pathlib import Path

import numpy as np
import pytest

from flinn import dataset_files
from flinn.data import Dataset, Trajectory
from flinn.errors import DataError


def dense(n_traj: int = 4, samples: int = 6, n: int = 2, dt: float = 1 / 3, seed: int = 0):
    rng = np.random.default_rng(seed)
    return Dataset(
        rng.standard_normal((n_traj, samples, n)) * 1e3,
        rng.standard_normal((n_traj, samples)),
        dt=dt,
        system="c1",
        state_names=[f"s{j}" for j in range(n)],
        metadata={"excitation": {"kind": "multisine", "seed": 7, "band": (0.1, 2.5)}},
    )


def ragged(seed: int = 1) -> Dataset:
    rng = np.random.default_rng(seed)
    lengths = [5, 2, 9]
    return Dataset(
        [rng.standard_normal((k, 3)) for k in lengths],
        [rng.standard_normal(k) for k in lengths],
        dt=0.001,
        state_names=("a", "b", "c"),
        metadata={"source": "bench log"},
    )


def assert_identical(a: Dataset, b: Dataset) -> None:
    """Bit-identical arrays and equal descriptions (no tolerance: round trips are exact)."""
    assert a.num_trajectories == b.num_trajectories
    for ta, tb in zip(a, b, strict=True):
        assert ta.x.dtype == tb.x.dtype == np.float64
        assert ta.x.tobytes() == tb.x.tobytes()
        assert ta.u.tobytes() == tb.u.tobytes()
    assert a.dt == b.dt
    assert a.state_names == b.state_names


# ----- construction and properties ----------------------------------------------------------


def test_dense_properties():
    ds = dense(n_traj=4, samples=6, n=2, dt=0.005)
    assert (ds.n, ds.num_trajectories, len(ds), ds.num_samples) == (2, 4, 4, 24)
    assert ds.is_dense and ds.lengths.tolist() == [6] * 4
    assert ds.x.shape == (4, 6, 2) and ds.u.shape == (4, 6)
    assert ds.rate == pytest.approx(200.0, rel=1e-12)
    np.testing.assert_allclose(ds.times, np.arange(6) * 0.005, rtol=0, atol=1e-15)
    traj = ds.trajectory(-1)
    assert isinstance(traj, Trajectory) and traj.dt == 0.005
    np.testing.assert_array_equal(traj.x, ds.x[3])
    np.testing.assert_array_equal(traj.u, ds.u[3])
    np.testing.assert_allclose(traj.times, ds.times, rtol=0, atol=0)
    assert [t.x.shape for t in ds] == [(6, 2)] * 4


def test_default_state_names_and_dense_from_equal_length_list():
    ds = Dataset([np.zeros((3, 2)), np.ones((3, 2))], [np.zeros(3), np.ones(3)], dt=0.1)
    assert ds.state_names == ("x1", "x2") and ds.system is None and ds.metadata == {}
    assert ds.is_dense and ds.x.shape == (2, 3, 2)


def test_accepts_torch_tensors():
    torch = pytest.importorskip("torch")
    x = torch.zeros(2, 4, 3, dtype=torch.float32, requires_grad=True)
    ds = Dataset(x, torch.zeros(2, 4), dt=0.01)
    assert ds.x.dtype == np.float64 and ds.x.shape == (2, 4, 3)


def test_ragged_dataset():
    ds = ragged()
    assert not ds.is_dense
    assert ds.lengths.tolist() == [5, 2, 9] and ds.num_samples == 16
    assert [t.x.shape for t in ds.trajectories()] == [(5, 3), (2, 3), (9, 3)]
    np.testing.assert_allclose(ds.trajectory(2).times, np.arange(9) * 0.001, rtol=0, atol=0)
    for field in ("x", "u", "times"):
        with pytest.raises(DataError, match=r"2-9 samples; use dataset\.trajectories\(\)"):
            getattr(ds, field)


def test_immutable():
    x = np.zeros((2, 3, 1))
    meta = {"a": [1, 2]}
    ds = Dataset(x, np.zeros((2, 3)), dt=0.1, metadata=meta)
    x[0, 0, 0] = 5.0  # the caller's array is copied
    meta["a"].append(3)
    assert ds.x[0, 0, 0] == 0.0 and ds.metadata == {"a": [1, 2]}
    with pytest.raises(ValueError, match="read-only"):
        ds.x[0, 0, 0] = 1.0
    with pytest.raises(ValueError, match="read-only"):
        ds.trajectory(0).u[0] = 1.0
    ds.metadata["a"] = None  # a copy: the dataset keeps its own
    assert ds.metadata == {"a": [1, 2]}


def test_metadata_is_normalized_to_its_json_round_trip():
    ds = Dataset(np.zeros((1, 2, 1)), np.zeros((1, 2)), dt=1.0, metadata={"band": (1, 2)})
    assert ds.metadata == {"band": [1, 2]}
    assert ds.with_metadata({"note": "x"}).metadata == {"band": [1, 2], "note": "x"}


def test_repr_and_summary():
    text = repr(dense(dt=0.005))
    assert text == (
        "Dataset(4 trajectories x 6 samples, dt=0.005 s (200 Hz), system='c1', states=('s0', 's1'))"
    )
    assert "1000 Hz" in repr(ragged()) and "2-9 samples (16 in all)" in repr(ragged())
    summary = ragged().summary()
    assert "trajectories: 3 (ragged)" in summary and "states:       a, b, c" in summary


# ----- validation errors --------------------------------------------------------------------


@pytest.mark.parametrize(
    ("x", "u", "match"),
    [
        (
            np.zeros((5, 2)),
            np.zeros((1, 5)),
            r"x must have shape \(N, K\+1, n\), got shape "
            r"\(5, 2\); for a single trajectory add a batch dimension",
        ),
        (np.zeros((1, 5, 2)), np.zeros(5), r"u must have shape \(N, K\+1\), got shape \(5,\)"),
        (np.zeros((2, 5, 2)), np.zeros((3, 5)), "x has 2 trajectories but u has 3"),
        (np.zeros((2, 5, 2)), np.zeros((2, 4)), "trajectory 0: x has 5 samples but u has 4"),
        (
            [np.zeros((3, 2)), np.zeros((4, 2))],
            [np.zeros(3), np.zeros(5)],
            "trajectory 1: x has 4 samples but u has 5",
        ),
        ([np.zeros((3, 2)), np.zeros((3, 1))], [np.zeros(3)] * 2, r"x\[1\] has 1 states but"),
        ([np.zeros(3)], [np.zeros(3)], r"x\[0\] must have shape \(K\+1, n\), got shape \(3,\)"),
        (np.zeros((2, 1, 2)), np.zeros((2, 1)), "trajectory 0 has 1 sample.*at least 2"),
        (np.zeros((0, 5, 2)), np.zeros((0, 5)), "dataset is empty"),
        ([], [], "dataset is empty"),
        (np.zeros((1, 5, 0)), np.zeros((1, 5)), "x has 0 states"),
        (np.full((1, 3, 1), "a"), np.zeros((1, 3)), "x must hold real numbers"),
    ],
)
def test_bad_shapes(x, u, match):
    with pytest.raises(DataError, match=match):
        Dataset(x, u, dt=0.1)


def test_nan_names_field_trajectory_sample_and_state():
    x = np.zeros((3, 6, 2))
    x[1, 4, 1] = np.nan
    x[2, 0, 0] = np.nan  # later in storage order: not the first bad value
    with pytest.raises(
        DataError,
        match=r"x has a non-finite value \(nan\) at trajectory 1, "
        r"sample 4, state 's1'",
    ):
        Dataset(x, np.zeros((3, 6)), dt=0.1, state_names=("s0", "s1"))


def test_inf_in_ragged_inputs():
    u = [np.zeros(3), np.array([0.0, 1.0, 2.0, -np.inf])]
    with pytest.raises(
        DataError,
        match=r"u has a non-finite value \(-inf\) at trajectory 1, "
        "sample 3",
    ):
        Dataset([np.zeros((3, 1)), np.zeros((4, 1))], u, dt=0.1)


@pytest.mark.parametrize("dt", [0.0, -0.01, np.nan, np.inf, "fast", "0.1", None])
def test_bad_dt(dt):
    with pytest.raises(DataError, match="dt must be"):
        Dataset(np.zeros((1, 3, 1)), np.zeros((1, 3)), dt=dt)


@pytest.mark.parametrize(
    ("names", "match"),
    [
        (("a",), "state_names has 1 entries but x has 2 states"),
        (("a", "a"), "state_names has duplicates: 'a'"),
        ("ab", "sequence of 2 strings"),
        (("a", 3), "non-empty strings"),
    ],
)
def test_bad_state_names(names, match):
    with pytest.raises(DataError, match=match):
        Dataset(np.zeros((1, 3, 2)), np.zeros((1, 3)), dt=0.1, state_names=names)


@pytest.mark.parametrize("metadata", [{"f": object()}, {"v": float("nan")}, ["a"]])
def test_bad_metadata(metadata):
    with pytest.raises(DataError, match="metadata"):
        Dataset(np.zeros((1, 3, 1)), np.zeros((1, 3)), dt=0.1, metadata=metadata)


def test_check_compatible():
    ds = dense(n=3, dt=0.005)
    ds.check_compatible(n=3, dt=0.005 * (1 + 1e-12), state_names=("s0", "s1", "s2"))
    with pytest.raises(DataError, match="dataset has 3 states but the model expects 2"):
        ds.check_compatible(n=2)
    with pytest.raises(
        DataError, match=r"dataset sampling period 0\.005 s does not match the model's 0\.001 s"
    ):
        ds.check_compatible(dt=0.001)
    with pytest.raises(DataError, match="state names"):
        ds.check_compatible(state_names=("x1", "x2", "x3"))


# ----- subsets ------------------------------------------------------------------------------


def test_split_is_seeded_disjoint_and_complete():
    ds = Dataset(np.arange(20.0).reshape(20, 1, 1).repeat(3, axis=1), np.zeros((20, 3)), dt=0.1)
    train, val = ds.split(0.25, seed=3)
    again_train, again_val = ds.split(0.25, seed=np.random.default_rng(3))
    ids = lambda d: d.x[:, 0, 0].astype(int).tolist()  # noqa: E731
    assert ids(train) == ids(again_train) and ids(val) == ids(again_val)
    assert len(val) == 5 and len(train) == 15
    assert set(ids(train)).isdisjoint(ids(val))
    assert sorted(ids(train) + ids(val)) == list(range(20))
    assert ids(train) == sorted(ids(train))  # original order kept
    assert ids(ds.split(0.25, seed=4)[1]) != ids(val)
    assert train.metadata == ds.metadata and train.dt == ds.dt


def test_split_keeps_one_trajectory_in_each_part():
    ds = dense(n_traj=3)
    assert [len(p) for p in ds.split(0.01, seed=0)] == [2, 1]
    assert [len(p) for p in ds.split(0.99, seed=0)] == [1, 2]
    with pytest.raises(DataError, match="cannot split a dataset of 1 trajectory"):
        ds.subset([0]).split(0.5, seed=0)
    with pytest.raises(DataError, match=r"validation_fraction must be in \(0, 1\)"):
        ds.split(1.0, seed=0)


def test_subset():
    ds = ragged()
    sub = ds.subset([2, 0, 2])
    assert sub.lengths.tolist() == [9, 5, 9]
    np.testing.assert_array_equal(sub.trajectory(1).x, ds.trajectory(0).x)
    assert sub.metadata == ds.metadata and sub.state_names == ds.state_names
    with pytest.raises(DataError, match="out of range for 3 trajectories"):
        ds.subset([3])
    with pytest.raises(DataError, match="indices is empty"):
        ds.subset([])


def test_concatenate():
    a, b = dense(n_traj=2, seed=0), dense(n_traj=3, samples=4, seed=1)
    both = a.concatenate(b)
    assert both.lengths.tolist() == [6, 6, 4, 4, 4] and not both.is_dense
    np.testing.assert_array_equal(both.trajectory(2).x, b.trajectory(0).x)
    assert both.system == "c1" and both.metadata == a.metadata
    other = b.with_metadata({"seed": 2})
    assert a.concatenate(other).metadata == {"parts": [a.metadata, other.metadata]}
    with pytest.raises(DataError, match=r"cannot concatenate .*periods 0\.333333 s and 0\.5 s"):
        a.concatenate(dense(dt=0.5))
    with pytest.raises(DataError, match=r"states \('s0', 's1'\) and \('s0', 's1', 's2'\)"):
        a.concatenate(dense(n=3))
    renamed = Dataset(b.x, b.u, dt=b.dt, system="c2", state_names=("p", "q"))
    with pytest.raises(DataError, match=r"\('p', 'q'\); systems 'c1' and 'c2'"):
        a.concatenate(renamed)
    anonymous = Dataset(b.x, b.u, dt=b.dt, state_names=b.state_names)
    assert anonymous.concatenate(a).system == "c1"


# ----- .npz files ---------------------------------------------------------------------------


@pytest.mark.parametrize("make", [dense, ragged])
def test_npz_round_trip_is_exact(tmp_path, make):
    ds = make()
    path = tmp_path / "data.npz"
    ds.save(path)
    back = Dataset.load(path)
    assert_identical(ds, back)
    assert back.system == ds.system and back.metadata == ds.metadata
    assert back.is_dense == ds.is_dense
    assert [p.name for p in tmp_path.iterdir()] == ["data.npz"]  # no temp file left behind


def test_npz_layout(tmp_path):
    dense().save(tmp_path / "d.npz")
    ragged().save(tmp_path / "r.npz")
    with np.load(tmp_path / "d.npz", allow_pickle=False) as f:
        assert sorted(f.files) == ["dt", "metadata", "u", "x"]
        assert f["x"].shape == (4, 6, 2) and f["u"].shape == (4, 6) and f["dt"].shape == ()
        assert f["metadata"].shape == () and f["metadata"].dtype.kind == "U"
        header = json.loads(f["metadata"].item())
    assert header["format"] == "flinn.dataset" and header["version"] == 1
    assert header["system"] == "c1" and header["state_names"] == ["s0", "s1"]
    assert header["metadata"]["excitation"]["seed"] == 7
    with np.load(tmp_path / "r.npz", allow_pickle=False) as f:
        assert sorted(f.files) == ["dt", "lengths", "metadata", "u", "x"]
        assert f["x"].shape == (16, 3) and f["u"].shape == (16,)
        assert f["lengths"].dtype == np.int64 and f["lengths"].tolist() == [5, 2, 9]


def test_plain_npz_with_x_u_dt_loads(tmp_path):
    path = tmp_path / "plain.npz"
    x = np.random.default_rng(0).standard_normal((2, 5, 3)).astype(np.float32)
    np.savez(path, x=x, u=np.ones((2, 5)), dt=0.01)
    ds = Dataset.load(path)
    assert ds.state_names == ("x1", "x2", "x3") and ds.system is None and ds.metadata == {}
    assert ds.x.dtype == np.float64 and np.array_equal(ds.x, x.astype(np.float64))


def test_save_overwrites_atomically(tmp_path):
    path = tmp_path / "data.npz"
    dense(seed=0).save(path)
    dense(seed=5).save(path)
    assert_identical(Dataset.load(path), dense(seed=5))
    assert len(list(tmp_path.iterdir())) == 1


def test_invalid_content_names_file(tmp_path):
    path = tmp_path / "bad.npz"
    x = np.zeros((1, 4, 2))
    x[0, 2, 0] = np.inf
    np.savez(path, x=x, u=np.zeros((1, 4)), dt=0.1)
    with pytest.raises(
        DataError,
        match=r"bad\.npz: x has a non-finite value \(inf\) at "
        "trajectory 0, sample 2, state 'x1'",
    ):
        Dataset.load(path)
    np.savez(path, x=np.zeros((1, 4, 2)), u=np.zeros((1, 4)), dt=np.array([0.1, 0.2]))
    with pytest.raises(DataError, match=r"dt must be a scalar, got shape \(2,\)"):
        Dataset.load(path)


def write_bytes(path: Path, data: bytes) -> Path:
    path.write_bytes(data)
    return path


@pytest.mark.parametrize(
    ("content", "match"),
    [
        ("random", "not a readable .npz archive"),
        ("text", "not a readable .npz archive"),
        ("other_keys", r"missing array\(s\) x, u, dt \(found: a, b"),
        ("truncated", "not a readable .npz archive"),
        ("npy", "single .npy array"),
        ("foreign_header", "metadata is not a flinn.dataset header"),
        ("newer_version", "format version 2 is not supported"),
        ("missing", "no such file"),
    ],
)
def test_not_a_dataset(tmp_path, content, match):
    path = tmp_path / "file.npz"
    if content == "random":
        write_bytes(path, np.random.default_rng(0).bytes(512))
    elif content == "text":
        path.write_text("trajectory,t,x1,u\n0,0,1,2\n")
    elif content == "other_keys":
        np.savez(path, a=np.zeros(3), b=np.ones(2))
    elif content == "truncated":
        dense().save(path)
        write_bytes(path, path.read_bytes()[:200])
    elif content == "npy":
        with open(path, "wb") as f:
            np.save(f, np.zeros(3))
    elif content in ("foreign_header", "newer_version"):
        header = (
            {"format": "other"}
            if content == "foreign_header"
            else {"format": "flinn.dataset", "version": 2}
        )
        np.savez(
            path,
            x=np.zeros((1, 2, 1)),
            u=np.zeros((1, 2)),
            dt=1.0,
            metadata=np.array(json.dumps(header)),
        )
    with pytest.raises(DataError, match=f"file.npz: .*{match}"):
        Dataset.load(path)


class _Plant:
    """Unpickling this creates a marker file: proof that code ran."""

    def __init__(self, marker: Path) -> None:
        self.marker = str(marker)

    def __reduce__(self):
        return (open, (self.marker, "w"))


@pytest.mark.parametrize("key", ["x", "metadata"])
def test_pickled_object_array_is_refused_without_running_code(tmp_path, key):
    marker = tmp_path / "pwned"
    arrays = {"x": np.zeros((1, 2, 1)), "u": np.zeros((1, 2)), "dt": 0.1}
    planted = np.empty(1, dtype=object)
    planted[0] = _Plant(marker)
    arrays[key] = planted
    path = tmp_path / "evil.npz"
    np.savez(path, **arrays)  # numpy pickles object arrays when saving
    with pytest.raises(DataError, match=f"array '{key}' holds pickled Python objects"):
        Dataset.load(path)
    assert not marker.exists()
    # The plant is live: unpickling it on purpose does create the marker.
    with np.load(path, allow_pickle=True) as f:
        f[key][0].close()
    assert marker.exists()


def test_raw_pickle_file_is_refused(tmp_path):
    import pickle

    marker = tmp_path / "pwned"
    path = write_bytes(tmp_path / "evil.npz", pickle.dumps(_Plant(marker)))
    with pytest.raises(DataError, match="not a readable .npz archive"):
        Dataset.load(path)
    assert not marker.exists()


@pytest.mark.parametrize("name", ["data.json", "data", "data.npy"])
def test_unknown_suffix(tmp_path, name):
    with pytest.raises(DataError, match="unknown dataset file type.*use .npz, .csv or .csv.gz"):
        dense().save(tmp_path / name)
    with pytest.raises(DataError, match="unknown dataset file type"):
        Dataset.load(tmp_path / name)
    assert list(tmp_path.iterdir()) == []


def test_zip_that_is_not_numpy(tmp_path):
    path = tmp_path / "zip.npz"
    with zipfile.ZipFile(path, "w") as z:
        z.writestr("x.npy", b"not an array")
    with pytest.raises(DataError, match="zip.npz: array 'x' is unreadable"):
        Dataset.load(path)


def npy_bytes(array: np.ndarray | None = None, *, header: dict | None = None) -> bytes:
    """The bytes of a .npy file: ``array`` saved by numpy, or ``header`` with no data."""
    buf = io.BytesIO()
    if array is not None:
        np.save(buf, array, allow_pickle=False)
    else:
        np.lib.format.write_array_header_1_0(buf, header)
    return buf.getvalue()


def write_npz_members(path: Path, members: dict[str, bytes], compress: bool = False) -> Path:
    method = zipfile.ZIP_DEFLATED if compress else zipfile.ZIP_STORED
    with zipfile.ZipFile(path, "w", compression=method) as z:
        for name, data in members.items():
            z.writestr(name, data)
    return path


def valid_members(**replace: bytes) -> dict[str, bytes]:
    members = {
        "x.npy": npy_bytes(np.zeros((1, 2, 1))),
        "u.npy": npy_bytes(np.zeros((1, 2))),
        "dt.npy": npy_bytes(np.array(0.1)),
    }
    return {**members, **replace}


@pytest.mark.parametrize("compress", [False, True])
@pytest.mark.parametrize("shape", [(10**6, 10**6), (2**40,), (3, 2**62, 1)])
def test_npz_header_claiming_a_huge_array_is_refused_before_reading(tmp_path, shape, compress):
    # A 100-byte member whose header claims terabytes: numpy would allocate first (MemoryError).
    lie = npy_bytes(header={"descr": "<f8", "fortran_order": False, "shape": shape})
    path = write_npz_members(tmp_path / "big.npz", valid_members(**{"x.npy": lie}), compress)
    with pytest.raises(DataError) as info:
        Dataset.load(path)
    message = str(info.value)
    assert "\n" not in message
    assert re.search(
        r"big\.npz: array 'x': its header claims shape .* bytes\) but the member holds \d+ bytes",
        message,
    )


def test_npz_member_size_is_capped(tmp_path, monkeypatch):
    path = tmp_path / "d.npz"
    dense().save(path)
    monkeypatch.setattr(dataset_files, "MAX_ARRAY_BYTES", 100)
    with pytest.raises(DataError, match=r"d\.npz: array 'x' is 384 bytes, above flinn's limit"):
        Dataset.load(path)


@pytest.mark.parametrize(
    ("member", "match"),
    [
        (npy_bytes(np.zeros((1, 2, 1)))[:-3], "its header claims shape"),
        (npy_bytes(np.zeros((1, 2, 1)))[:40], "is unreadable"),
        (b"\x93NUMPY\x01\x00\xff\xff" + b" " * 100, "has a 65535-byte .npy header"),
        (
            npy_bytes(header={"descr": "<f8", "fortran_order": False, "shape": (-2, 1, 1)}),
            "has an invalid header",
        ),
        (npy_bytes(header={"descr": "|V0", "fortran_order": False, "shape": (1, 2, 1)}), "invalid"),
        (npy_bytes(header={"descr": "|O", "fortran_order": False, "shape": (1,)}), "pickled"),
    ],
    ids=["short_data", "cut_header", "huge_header", "negative_dim", "empty_dtype", "object"],
)
def test_npz_bad_member_headers(tmp_path, member, match):
    path = write_npz_members(tmp_path / "bad.npz", valid_members(**{"x.npy": member}))
    with pytest.raises(DataError, match=rf"bad\.npz: array 'x'.*{match}") as info:
        Dataset.load(path)
    assert "\n" not in str(info.value)


def test_npz_fortran_order_and_compressed_members_load(tmp_path):
    x = np.asfortranarray(np.arange(12.0).reshape(2, 3, 2))
    path = tmp_path / "f.npz"
    np.savez_compressed(path, x=x, u=np.ones((2, 3)), dt=0.5)
    np.testing.assert_array_equal(Dataset.load(path).x, x)


def test_npz_loading_never_unpickles(tmp_path, monkeypatch):
    import pickle

    def refuse(*args, **kwargs):
        raise AssertionError("flinn tried to unpickle")

    for name in ("load", "loads", "Unpickler"):
        monkeypatch.setattr(pickle, name, refuse)
    planted = np.empty(1, dtype=object)
    planted[0] = {"a": 1}
    buf = io.BytesIO()
    np.save(buf, planted, allow_pickle=True)
    path = write_npz_members(tmp_path / "p.npz", valid_members(**{"u.npy": buf.getvalue()}))
    with pytest.raises(DataError, match="array 'u' holds pickled Python objects"):
        Dataset.load(path)
    path.write_bytes(b"\x80\x04K\x01.")  # a pickle stream, not a zip
    with pytest.raises(DataError, match="not a readable .npz archive"):
        Dataset.load(path)


@pytest.mark.parametrize("value", [1e300, -3.5e38, 1e39])
@pytest.mark.parametrize("field", ["x", "u"])
def test_values_beyond_float32_are_refused(tmp_path, field, value):
    x, u = np.zeros((2, 3, 2)), np.zeros((2, 3))
    if field == "x":
        x[1, 2, 1] = value
        where = "trajectory 1, sample 2, state 'x2'"
    else:
        u[1, 2] = value
        where = "trajectory 1, sample 2"
    number = re.escape(f"{value:g}")
    expected = rf"{field} has a value beyond float32's range \({number}, .*\) at {where}$"
    with pytest.raises(DataError, match=expected):
        Dataset(x, u, dt=0.1)
    path = tmp_path / "big.npz"
    np.savez(path, x=x, u=u, dt=0.1)
    with pytest.raises(DataError, match=rf"big\.npz: {expected}"):
        Dataset.load(path)


def test_float32_extremes_are_accepted():
    top = float(np.finfo(np.float32).max)
    ds = Dataset(np.array([[[top], [-top]]]), np.array([[-top, 5e-324]]), dt=1.0)
    assert ds.x.max() == top and ds.u[0, 1] == 5e-324


def test_csv_value_beyond_float32_names_line_and_column(tmp_path):
    path = tmp_path / "big.csv"
    path.write_text("trajectory,t,x1,u\n0,0,1,1\n0,0.1,2,1e300\n")
    with pytest.raises(
        DataError, match=r"big\.csv: line 3, column 'u': 1e\+300 is beyond float32's range"
    ):
        Dataset.load(path)


@pytest.mark.parametrize("suffix", [".npz", ".csv"])
def test_permission_error_is_reported_as_such(tmp_path, monkeypatch, suffix):
    path = tmp_path / f"locked{suffix}"
    dense().save(path)

    def denied(file, *args, **kwargs):
        raise PermissionError(13, "Permission denied", str(file))

    # Tests run as root here, where chmod does not deny reads: make open() deny instead.
    monkeypatch.setattr(dataset_files, "open", denied, raising=False)
    with pytest.raises(DataError, match=rf"locked\{suffix}: cannot read: permission denied$"):
        Dataset.load(path)


@pytest.mark.skipif(os.name != "posix" or os.geteuid() == 0, reason="root reads any file")
@pytest.mark.parametrize("suffix", [".npz", ".csv"])
def test_unreadable_file_mode(tmp_path, suffix):
    path = tmp_path / f"locked{suffix}"
    dense().save(path)
    path.chmod(0)
    with pytest.raises(DataError, match="cannot read: permission denied$"):
        Dataset.load(path)


@pytest.mark.parametrize("suffix", [".npz", ".csv"])
def test_folder_or_missing_file(tmp_path, suffix):
    (tmp_path / f"folder{suffix}").mkdir()
    with pytest.raises(DataError, match=rf"folder\{suffix}: cannot read: is a directory$"):
        Dataset.load(tmp_path / f"folder{suffix}")
    with pytest.raises(DataError, match=rf"gone\{suffix}: cannot read: no such file$"):
        Dataset.load(tmp_path / f"gone{suffix}")


def flinn_header(**fields) -> bytes:
    header = {"format": "flinn.dataset", "version": 1, "state_names": None, **fields}
    return npy_bytes(np.array(json.dumps(header)))


@pytest.mark.parametrize(
    ("members", "match"),
    [
        ({"metadata.npy": flinn_header(state_names=5)}, "state_names must be a sequence"),
        ({"metadata.npy": flinn_header(state_names={"a": 1})}, "state_names must be a seq"),
        ({"metadata.npy": npy_bytes(np.array("[" * 5000 + "]" * 5000))}, "nested too deeply"),
        (
            {"dt.npy": npy_bytes(np.array(5, dtype="datetime64[ns]"))},
            "dt must be a real number of seconds, got dtype datetime64",
        ),
        (
            {"lengths.npy": npy_bytes(np.array([[1, 1], [1, 1]]))},
            r"lengths must be non-negative integers of shape \(N,\), got int64 of shape \(2, 2\)$",
        ),
        (
            {
                "x.npy": npy_bytes(np.zeros((1, 3, 1))),
                "u.npy": npy_bytes(np.zeros((1, 3))),
                "dt.npy": npy_bytes(np.array(1e308)),
            },
            r"dt=1e\+308 s times 2 steps overflows",
        ),
    ],
    ids=["names_number", "names_object", "deep_json", "datetime_dt", "lengths_2d", "dt_overflow"],
)
def test_npz_fields_of_the_wrong_kind(tmp_path, members, match):
    path = write_npz_members(tmp_path / "odd.npz", valid_members(**members))
    with pytest.raises(DataError, match=rf"odd\.npz: .*{match}") as info:
        Dataset.load(path)
    assert "\n" not in str(info.value)


# ----- .csv files ---------------------------------------------------------------------------


@pytest.mark.parametrize("make", [dense, ragged])
def test_csv_round_trip_is_exact(tmp_path, make):
    ds = make()
    path = tmp_path / "data.csv"
    ds.save(path)
    back = Dataset.load(path)
    assert_identical(ds, back)
    again = Dataset.from_csv(path, dt=ds.dt, system="c9")
    assert_identical(ds, again) and again.system == "c9"


def test_csv_layout(tmp_path):
    path = tmp_path / "d.csv"
    Dataset(
        np.array([[[0.1, 2.0], [3.0, -4.5]]]),
        np.array([[1e-300, 7.0]]),
        dt=0.1,
        state_names=("pos", "vel"),
    ).to_csv(path)
    assert path.read_text() == (
        "trajectory,t,pos,vel,u\n0,0.0,0.1,2.0,1e-300\n0,0.1,3.0,-4.5,7.0\n"
    )


def write_csv(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "log.csv"
    path.write_text(text)
    return path


def test_csv_labels_and_spacing(tmp_path):
    path = write_csv(
        tmp_path,
        "trajectory, t, theta, omega, u\n"
        "run_a, 10.0, 1, 2, 3\nrun_a, 10.5, 4, 5, 6\n"
        "\n"
        "run_b, 0, 7, 8, 9\nrun_b, 0.5, 1, 1, 1\nrun_b, 1.0, 2, 2, 2\n",
    )
    ds = Dataset.from_csv(path)
    assert ds.state_names == ("theta", "omega") and ds.dt == 0.5
    assert ds.lengths.tolist() == [2, 3]
    np.testing.assert_array_equal(ds.trajectory(0).x, [[1.0, 2.0], [4.0, 5.0]])
    np.testing.assert_array_equal(ds.trajectory(1).u, [9.0, 1.0, 2.0])


@pytest.mark.parametrize(
    ("text", "match"),
    [
        (
            "trajectory,t,x1,u\n0,0,1,1\n0,0.1,1,1\n0,0.2001,1,1\n",
            r"t is not evenly spaced: step 0\.1001 s at line 4 \(trajectory '0'\)",
        ),
        (
            "trajectory,t,x1,u\n0,0,1,1\n0,0.1,1,1\n1,0,1,1\n1,0.2,1,1\n",
            r"t is not evenly spaced: .*line 5 \(trajectory '1'\)",
        ),
        ("trajectory,t,x1,u\n0,0,1,1\n0,0.1,1,1\n0,0.1,1,1\n", "t is not increasing"),
        ("trajectory,t,x1,u\n0,0.2,1,1\n0,0.1,1,1\n", "t is not increasing"),
        ("t,x1,u\n0,1,1\n0.1,1,1\n", "column 'trajectory' is missing"),
        ("trajectory,x1,u\n0,1,1\n0,1,1\n", "column 't' is missing"),
        ("trajectory,t,x1,x2\n0,0,1,1\n0,0.1,1,1\n", "column 'u' is missing"),
        ("trajectory,t,u,u\n0,0,1,1\n", "column 'u' is repeated"),
        ("trajectory,t,u\n0,0,1\n0,1,1\n", "no state columns between 't' and 'u'"),
        (
            "trajectory,t,x1,x2,u\n0,0,1,1,1\n0,0.1,1,abc,1\n",
            r"line 3, column 'x2': 'abc' is not a number",
        ),
        ("trajectory,t,x1,u\n0,0,1,1\n0,0.1,nan,1\n", r"line 3, column 'x1': nan is not finite"),
        ("trajectory,t,x1,u\n0,0,1,1\n0,0.1,1\n", "line 3 has 3 fields but the header has 4"),
        ("", "file is empty"),
        ("\n\n", "file is empty"),
        ("trajectory,t,x1,u\n", "has a header but no data rows"),
        (
            "trajectory,t,x1,u\na,0,1,1\na,1,1,1\nb,0,1,1\nb,1,1,1\na,2,1,1\na,3,1,1\n",
            r"rows of trajectory 'a' are not contiguous \(again at line 6\)",
        ),
        (  # interleaved, as loggers that write every channel at each tick do
            "trajectory,t,x1,u\na,0,1,1\nb,0,1,1\na,1,1,1\nb,1,1,1\n",
            r"trajectory 'a' are not contiguous \(again at line 4\): sort the file by trajectory",
        ),
        ("trajectory,t,x1,u\na,0,1,1\na,1,1,1\nb,0,1,1\n", "trajectory 'b' has 1 sample"),
        ("trajectory,t,x,x,u\n0,0,1,1,1\n0,1,1,1,1\n", "state_names has duplicates: 'x'"),
        (
            'trajectory,t,"a\nb","a\nb",u\n0,0,1,1,1\n0,1,1,1,1\n',
            r"state_names has duplicates: 'a\\nb'$",
        ),
        (f"trajectory,t,x1,u,{'n' * 500}\n0,0,1,1,1\n", r"column 'nnnn*\.\.\.' after 'u'"),
        (
            "trajectory,t,x1,u,note\n0,0,1,1,a\n0,1,1,1,b\n",
            r"column 'note' after 'u' is not part of the layout trajectory,t,<states>,u",
        ),
        ("trajectory,t,x1,u,u2\n0,0,1,1,1\n0,1,1,1,1\n", "column 'u2' after 'u'"),
        ("id,trajectory,t,x1,u\n7,0,0,1,1\n7,0,1,1,1\n", "column 'id' before 't'"),
        ("t,x1,trajectory,u\n0,1,0,1\n1,1,0,1\n", "'trajectory' is among the state columns"),
    ],
)
def test_bad_csv(tmp_path, text, match):
    path = write_csv(tmp_path, text)
    with pytest.raises(DataError, match=f"log.csv: .*{match}"):
        Dataset.from_csv(path)


def test_csv_dt_must_match(tmp_path):
    path = write_csv(tmp_path, "trajectory,t,x1,u\n0,0,1,1\n0,0.002,1,1\n0,0.004,1,1\n")
    assert Dataset.from_csv(path, dt=0.002 * (1 + 1e-9)).dt == 0.002 * (1 + 1e-9)
    with pytest.raises(DataError, match="dt=0.001 s was given but the t column steps by 0.002 s"):
        Dataset.from_csv(path, dt=0.001)


def test_csv_missing_or_binary_file(tmp_path):
    with pytest.raises(DataError, match="nope.csv: cannot read"):
        Dataset.load(tmp_path / "nope.csv")
    path = tmp_path / "bin.csv"
    path.write_bytes(b"\xff\xfe\x00garbage")
    with pytest.raises(DataError, match="bin.csv: not a UTF-8 text file"):
        Dataset.load(path)
    path.write_bytes(b"trajectory,t,x1,u\n0,0\x00,1,1\n")
    with pytest.raises(DataError, match="bin.csv: "):
        Dataset.load(path)


@pytest.mark.parametrize("name", ["u", "t", "trajectory", " x", "a\rb", "a\nb", "\ud800"])
def test_to_csv_refuses_unwritable_state_names(tmp_path, name):
    ds = Dataset(np.zeros((1, 2, 2)), np.zeros((1, 2)), dt=1.0, state_names=(name, "b"))
    with pytest.raises(DataError, match="cannot be a CSV column"):
        ds.to_csv(tmp_path / "d.csv")
    assert list(tmp_path.iterdir()) == []


def test_failed_save_leaves_old_file_and_no_temp(tmp_path, monkeypatch):
    path = tmp_path / "data.npz"
    dense(seed=0).save(path)

    def broken_savez(f, **arrays):
        f.write(b"half a file")
        raise OSError("disk full")

    monkeypatch.setattr(np, "savez", broken_savez)
    with pytest.raises(OSError, match="disk full"):
        dense(seed=5).save(path)
    monkeypatch.undo()
    assert_identical(Dataset.load(path), dense(seed=0))
    assert [p.name for p in tmp_path.iterdir()] == ["data.npz"]


def test_with_state_order_moves_columns_with_their_names() -> None:
    x = np.arange(2 * 3 * 2, dtype=np.float64).reshape(2, 3, 2)
    data = Dataset(x, np.zeros((2, 3)), 0.1, state_names=("a", "b"))
    swapped = data.with_state_order(["b", "a"])
    assert swapped.state_names == ("b", "a")
    np.testing.assert_array_equal(swapped.x, x[..., ::-1])
    with pytest.raises(DataError, match="not \\('a', 'c'\\) in another order"):
        data.with_state_order(["a", "c"])
