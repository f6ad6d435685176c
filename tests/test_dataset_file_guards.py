"""What a dataset file may hold (issue 25 defects 7 and 10, issue 21 item 5): CSV numbers are
plain ASCII decimals, gzipped CSVs read and write directly, and an .npz is read only as far
as flinn uses it, within this machine's memory."""

from __future__ import annotations

import gzip
import tracemalloc
import zipfile
from pathlib import Path

import numpy as np
import pytest

from flinn import memory_budget
from flinn.data import Dataset
from flinn.errors import DataError


def _csv(path: Path, value: str) -> Path:
    rows = "".join(f"0,{k * 0.01:.2f},0.1,0.2,{value if k == 3 else '0.5'}\n" for k in range(8))
    path.write_text("trajectory,t,x1,x2,u\n" + rows, encoding="utf-8")
    return path


@pytest.mark.parametrize(
    "value", ["1_000", "\u0661\u0662", "\uff11", "1\u00a0", "1_0.5", "0x10", "1e1_0"]
)
def test_csv_numbers_must_be_plain_ascii_decimals(tmp_path: Path, value: str) -> None:
    with pytest.raises(DataError, match="line 5, column 'u': .* is not a number") as info:
        Dataset.load(_csv(tmp_path / "odd.csv", value))
    assert "\n" not in str(info.value)


@pytest.mark.parametrize("value", ["1000", "-1.5e-3", "+2.", ".5", " 7 ", "1E3"])
def test_csv_plain_decimals_still_read(tmp_path: Path, value: str) -> None:
    data = Dataset.load(_csv(tmp_path / "ok.csv", value))
    assert data.u[0, 3] == float(value)


def test_a_gzipped_csv_round_trips_exactly(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    data = Dataset(rng.normal(size=(3, 6, 2)), rng.normal(size=(3, 6)), 0.01)
    data.save(tmp_path / "logs.csv.gz")
    with gzip.open(tmp_path / "logs.csv.gz", "rt") as fh:
        assert fh.readline() == "trajectory,t,x1,x2,u\n"
    back = Dataset.load(tmp_path / "logs.csv.gz")
    assert np.array_equal(back.x, data.x) and np.array_equal(back.u, data.u)
    assert back.dt == data.dt


def test_a_damaged_gzip_and_other_gz_files_are_one_line(tmp_path: Path) -> None:
    data = Dataset(np.zeros((1, 4, 2)), np.linspace(0, 1, 4)[None], 0.01)
    data.save(tmp_path / "logs.csv.gz")
    torn = tmp_path / "torn.csv.gz"
    torn.write_bytes((tmp_path / "logs.csv.gz").read_bytes()[:-12])
    plain = _csv(tmp_path / "plain.csv.gz", "0.5")  # a CSV named .gz
    for path, message in ((torn, "gzip"), (plain, "gzip"), (tmp_path / "a.npz.gz", ".csv.gz")):
        with pytest.raises(DataError, match=message) as info:
            Dataset.load(path)
        assert "\n" not in str(info.value)


def test_an_npz_is_read_only_as_far_as_flinn_uses_it(tmp_path: Path) -> None:
    rng = np.random.default_rng(1)
    path = tmp_path / "extra.npz"
    junk = np.zeros(16 * 2**20 // 8)  # 16 MiB that flinn has no use for
    np.savez_compressed(
        path,
        x=rng.normal(size=(2, 5, 2)),
        u=rng.normal(size=(2, 5)),
        dt=0.1,
        junk1=junk,
        junk2=junk,
    )
    tracemalloc.start()
    try:
        data = Dataset.load(path)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert data.x.shape == (2, 5, 2)
    assert peak < 4 * 2**20, f"reading the dataset took {peak} bytes"  # not the 32 MiB of junk


def test_an_npz_whose_arrays_would_not_fit_in_memory_is_refused(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    rng = np.random.default_rng(2)
    path = tmp_path / "big.npz"
    np.savez(path, x=rng.normal(size=(4, 500, 2)), u=rng.normal(size=(4, 500)), dt=0.1)
    monkeypatch.setattr(memory_budget, "machine_memory", lambda: 20_000)  # a 20 kB machine
    with pytest.raises(DataError, match="big.npz: its arrays would take .* machine's memory"):
        Dataset.load(path)
    monkeypatch.setattr(memory_budget, "machine_memory", lambda: 10**9)
    assert Dataset.load(path).num_trajectories == 4


def test_a_repeated_used_member_is_still_refused(tmp_path: Path) -> None:
    path = tmp_path / "twice.npz"
    np.savez(path, x=np.zeros((1, 3, 1)), u=np.zeros((1, 3)), dt=0.1)
    with zipfile.ZipFile(path, "a") as z, pytest.warns(UserWarning, match="Duplicate name"):
        z.writestr("x.npy", z.read("x.npy"))
    with pytest.raises(DataError, match="array 'x' appears twice"):
        Dataset.load(path)
