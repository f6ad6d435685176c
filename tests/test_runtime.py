"""Tests for flinn.runtime: thread counts and device names, refused with one ConfigError line."""

from __future__ import annotations

import pytest
import torch

from flinn.cli import main
from flinn.errors import ConfigError
from flinn.runtime import resolve_device, set_threads


@pytest.fixture(autouse=True)
def _keep_threads():
    before = torch.get_num_threads()
    yield
    torch.set_num_threads(before)


def test_set_threads_from_argument_and_environment(monkeypatch):
    assert set_threads(1) == 1
    monkeypatch.setenv("FLINN_THREADS", "1")
    assert set_threads() == 1
    monkeypatch.delenv("FLINN_THREADS")
    assert set_threads() == 1  # the default


@pytest.mark.parametrize("threads", [0, -3, 1.5, "2", True])
def test_bad_thread_count(threads):
    with pytest.raises(ConfigError, match="threads must be a positive integer") as info:
        set_threads(threads)
    assert "\n" not in str(info.value)


@pytest.mark.parametrize("text", ["", "two", "1.5", "0", "-1", "1e3"])
def test_bad_flinn_threads_environment(monkeypatch, text):
    monkeypatch.setenv("FLINN_THREADS", text)
    with pytest.raises(ConfigError, match="FLINN_THREADS must be a positive integer"):
        set_threads()


def test_cli_reports_bad_flinn_threads_in_one_line(monkeypatch, capsys):
    monkeypatch.setenv("FLINN_THREADS", "lots")
    assert main(["systems"]) == 2
    err = capsys.readouterr().err
    assert err == "flinn: error: FLINN_THREADS must be a positive integer, got 'lots'\n"


def test_resolve_device_accepts_the_documented_forms():
    assert resolve_device("cpu") == torch.device("cpu")
    assert resolve_device(torch.device("cpu")) == torch.device("cpu")
    expected = "cuda" if torch.cuda.is_available() else "cpu"
    assert resolve_device("auto").type == expected
    assert resolve_device().type == expected


@pytest.mark.parametrize(
    "device", ["foo", "meta", "mps", "CPU", "cuda:", "cuda:-1", "cuda:x", "cpu:0", " cpu", 3]
)
def test_resolve_device_refuses_anything_else(device):
    with pytest.raises(ConfigError, match="device") as info:
        resolve_device(device)
    assert "\n" not in str(info.value)


@pytest.mark.skipif(torch.cuda.is_available(), reason="checks a machine without CUDA")
@pytest.mark.parametrize("device", ["cuda", "cuda:0", "cuda:7"])
def test_cuda_without_cuda(device):
    with pytest.raises(ConfigError, match="CUDA is not available here"):
        resolve_device(device)


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")
def test_cuda_device_index_out_of_range():
    assert resolve_device("cuda:0") == torch.device("cuda", 0)
    count = torch.cuda.device_count()
    with pytest.raises(ConfigError, match=f"has {count} CUDA device"):
        resolve_device(f"cuda:{count}")


@pytest.mark.parametrize("device", ["foo", "meta"])
def test_cli_reports_a_bad_device_in_one_line(tmp_path, capsys, device):
    import numpy as np

    from flinn.data import Dataset

    data = tmp_path / "d.npz"
    rng = np.random.default_rng(0)  # varying data, so that only the device is wrong
    Dataset(rng.standard_normal((3, 5, 2)), rng.standard_normal((3, 5)), dt=0.1).save(data)
    argv = ["train", "--data", str(data), "--device", device, "--out", str(tmp_path / "run")]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err == f"flinn: error: unknown device {device!r}; use auto, cpu, cuda or cuda:N\n"


def test_a_thread_count_beyond_the_machine_is_refused(monkeypatch: pytest.MonkeyPatch) -> None:
    from flinn.runtime import max_threads

    before = torch.get_num_threads()
    with pytest.raises(ConfigError, match=f"threads must be at most {max_threads()}"):
        set_threads(100_000)
    monkeypatch.setenv("FLINN_THREADS", str(max_threads() + 1))
    with pytest.raises(ConfigError, match="FLINN_THREADS must be at most"):
        set_threads(None)
    assert torch.get_num_threads() == before  # nothing was set
