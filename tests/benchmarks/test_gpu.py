"""benchmarks/gpu.py in its smoke form (CPU, tiny preset, one step per row): the table has its
12 rows (2 settings x 3 methods x 2 precisions) of 8 cells, and asking for CUDA where there is
none is a clear exit 2, not a traceback."""
from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import pytest
import torch

REPO = Path(__file__).resolve().parents[2]


def gpu_script():
    spec = importlib.util.spec_from_file_location("benchmarks_gpu", REPO / "benchmarks" / "gpu.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_smoke_form_prints_the_full_table_shape(tmp_path, capsys):
    gpu = gpu_script()
    out = tmp_path / "gpu.json"
    assert gpu.main(["--smoke", "--steps", "1", "--out", str(out)]) == 0
    lines = capsys.readouterr().out.splitlines()
    table = [line for line in lines if line.startswith("| ") and not line.startswith("| setting")]
    cells = [[c.strip() for c in line.strip("|").split("|")] for line in table]
    assert len(cells) == 12 and all(len(row) == len(gpu.COLUMNS) for row in cells), lines
    assert [(r[0], r[3], r[4]) for r in cells] == [(s, m, p) for s, _, _ in gpu.SETTINGS for m in gpu.METHODS
                                                  for p in gpu.PRECISIONS]
    assert all(float(r[5]) > 0 for r in cells)
    assert all((r[6] != "-") == (r[3] == "cross") for r in cells)  # the transfer's share: cross only
    assert all(r[7] == "-" for r in cells)  # peak memory is CUDA's
    rows = json.loads(out.read_text())["rows"]
    assert len(rows) == 12 and all(row["final_loss"] == row["final_loss"] for row in rows)  # not NaN


@pytest.mark.skipif(torch.cuda.is_available(), reason="CUDA is here")
def test_asking_for_cuda_without_it_exits_2_naming_the_flag():
    with pytest.raises(SystemExit) as exc:
        gpu_script().main(["--device", "cuda"])
    assert "--device cuda: CUDA is not available" in str(exc.value.code)
