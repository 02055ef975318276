"""One run uses the cores it is given (issue 24): the count `crossview train` and `compare` train with."""
from __future__ import annotations

import os

import numba
import pytest
import torch

# As in training: the compiled search puts numba on its workqueue layer before its pool starts
# (on numba's OpenMP layer its count is the OpenMP runtime's, which torch shares).
import crossview.geometry.transfer.compiled  # noqa: F401,E402
from crossview.threads import MAX_THREADS, available_cores, threads_applied, threads_for_run


def test_the_count_is_the_request_else_omp_num_threads_else_every_core(monkeypatch):
    assert threads_for_run(3) == 3
    monkeypatch.setenv("OMP_NUM_THREADS", "1")  # a worker's share, a benchmark's one thread
    assert threads_for_run(None) == 1
    assert threads_for_run(2) == 2  # the request wins
    monkeypatch.delenv("OMP_NUM_THREADS")
    assert threads_for_run(None) == available_cores()


@pytest.mark.parametrize("bad", [0, -1, MAX_THREADS + 1, True, 2.0, "2"])
def test_a_bad_request_is_refused_naming_the_flag(bad):
    with pytest.raises(ValueError, match="--threads"):
        threads_for_run(bad)


@pytest.mark.parametrize("bad", ["0", "two", "99999"])
def test_a_bad_environment_count_is_refused_naming_the_variable(monkeypatch, bad):
    monkeypatch.setenv("OMP_NUM_THREADS", bad)
    with pytest.raises(ValueError, match="OMP_NUM_THREADS"):
        threads_for_run(None)


def test_the_count_holds_in_its_block_and_is_given_back(monkeypatch):
    monkeypatch.delenv("OMP_NUM_THREADS", raising=False)
    before = torch.get_num_threads(), numba.get_num_threads()
    target = 2 if before[0] != 2 else 1
    with threads_applied(target):
        assert torch.get_num_threads() == target
        assert numba.get_num_threads() == min(target, numba.config.NUMBA_NUM_THREADS)
        assert os.environ["OMP_NUM_THREADS"] == str(target)
    assert (torch.get_num_threads(), numba.get_num_threads()) == before
    assert "OMP_NUM_THREADS" not in os.environ


def test_train_refuses_a_bad_count_before_reading_the_spec(tmp_path, capsys):
    from crossview.cli import main

    assert main(["train", str(tmp_path / "missing.yaml"), "--out", str(tmp_path / "o"), "--threads", "0"]) == 2
    assert "--threads" in capsys.readouterr().err
    assert main(["compare", "--rig", str(tmp_path), "--out", str(tmp_path / "g"), "--threads", "0"]) == 2
    assert "--threads" in capsys.readouterr().err
