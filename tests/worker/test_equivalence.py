"""The same spec trained offline (``crossview train``) and through the service (a worker on one
thread, the rig uploaded through the API and materialized from its manifest) gives the same
final metrics and the same metric series, to the last digit."""
from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from tests.server.conftest import serving
from tests.server.rigdata import loaded_rig
from tests.worker.service import TINY, metric_series, queue_runs, wait_until_final


@pytest.mark.parametrize("database_url", ["sqlite"], indirect=True)
def test_offline_and_worker_give_the_same_metrics(settings, synth_folder, workers, tmp_path):
    spec = {**TINY, "method": "cross", "labeled_cameras": ["cam00", "cam01"]}
    spec_file = tmp_path / "spec.json"
    spec_file.write_text(json.dumps({**spec, "rig": str(synth_folder)}))
    one_thread = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "NUMBA_NUM_THREADS": "1"}
    offline = subprocess.run([sys.executable, "-m", "crossview.cli", "train", str(spec_file), "--out",
                              str(tmp_path / "offline"), "--quiet"], env=one_thread, capture_output=True, text=True,
                             timeout=300)
    assert offline.returncode == 0, offline.stderr[-3000:]
    expected = json.loads((tmp_path / "offline" / "result.json").read_text())
    lines = [json.loads(line) for line in (tmp_path / "offline" / "metrics.jsonl").read_text().splitlines()]

    with serving(settings) as api:
        rig = loaded_rig(api, synth_folder)
        run = queue_runs(api.services, rig, [("cross", ["cam00", "cam01"])], spec=spec)[0]
        workers.start(api.server.url, "--exit-when-idle", "2", threads=1)
        assert wait_until_final(api.services, [run]) == {run: "succeeded"}, workers.logs()
        result = api.services.runs.get(run).result
        series = metric_series(api.services, run)

    assert result["metrics"] == expected["metrics"]  # dict equality of floats: every digit
    assert result["per_camera"] == expected["per_camera"]
    assert result["final_losses"] == expected["final_losses"]
    offline_series: dict[str, list] = {}
    for line in lines:
        for name, value in line.items():
            if name != "iteration":
                offline_series.setdefault(name, []).append((line["iteration"], value))
    assert series == offline_series
