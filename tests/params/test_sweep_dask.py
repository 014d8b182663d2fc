"""`thorax sweep` on a 2-worker Dask LocalCluster: a worker process killed (SIGKILL) in the middle
of a case; the scheduler hands the case to a fresh worker, the case resumes from its checkpoint,
and the table comes out complete and equal to uninterrupted runs."""
import csv
import json
import os
import signal
import threading
import time

import pytest

from taichi_thorax.params.executor import Executor
from taichi_thorax.params.spec import load_study
from taichi_thorax.params.sweep import run_sweep


def _kill_when_checkpointed(folder, stop: threading.Event, killed: list):
    """SIGKILL the process running the case in `folder` once it has written a checkpoint."""
    while not stop.is_set():
        try:
            st = json.loads((folder / "status.json").read_text())
        except (OSError, ValueError):
            st = {}
        if st.get("state") == "running" and (folder / "checkpoint.npz").is_file():
            pid = st["owner"]["pid"]
            os.kill(pid, signal.SIGKILL)
            killed.append(pid)
            return
        time.sleep(0.02)


def test_sweep_survives_a_killed_worker(write_spec, tmp_path):
    spec = write_spec("""
        threads_per_case = 1
        outputs = ["top_displacement_mm", "strain"]
        [set]
        duration_ms = 3000.0
        checkpoint_every_ms = 200.0
        [sweep]
        cases = [{ "material.E_pa" = 5000.0 }, { "material.E_pa" = 5000.0, sample_every_ms = 20.0 },
                 { "material.E_pa" = 7000.0 }]
        """)
    study, out = load_study(spec, "sweep"), tmp_path / "sweep"
    stop, killed = threading.Event(), []
    killer = threading.Thread(target=_kill_when_checkpointed, args=(out / "cases" / "0001", stop, killed))
    killer.start()
    try:
        with Executor(workers=2, threads_per_case=1) as ex:
            assert ex.slots == 2
            s = run_sweep(study, out, ex)
    finally:
        stop.set()
        killer.join()
    assert killed and killed[0] != os.getpid()
    rows = list(csv.DictReader((out / "cases.csv").open()))
    assert [r["status"] for r in rows] == ["finished"] * 3 and s["failed"] == []
    assert rows[0]["segments"] == "2" and rows[1]["segments"] == "1"  # 0001 resumed once
    # the resumed case equals the same case run without a stop
    assert float(rows[0]["top_displacement_mm"]) == pytest.approx(float(rows[1]["top_displacement_mm"]), rel=1e-6)
    summ = json.loads((out / "cases" / "0003" / "summary.json").read_text())
    assert float(rows[2]["strain"]) == pytest.approx(summ["analytic"]["strain"], rel=5e-3)
    assert (out / "sweep.png").is_file()
