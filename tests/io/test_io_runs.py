"""Run folders: one writer at a time, a dead run is seen as dead, leftovers of a kill are removed,
and an earlier run is never overwritten without --resume or --overwrite."""
import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from taichi_thorax.io.atomic import _tmp_for
from taichi_thorax.io.runs import RunError, RunFolder

ROOT = Path(__file__).resolve().parents[2]
CONFIG = {"mesh": "coarse"}

# a run that takes the folder, says so, and waits to be killed
_HOLDER = """
import sys, time
from taichi_thorax.io.runs import RunFolder
run = RunFolder(sys.argv[1]).open({"mesh": "coarse"})
run.set_status("running", step=3)
print("locked", flush=True)
time.sleep(120)
"""


@pytest.fixture()
def holder(tmp_path):
    """A live process holding the run folder tmp_path/'r' (killed with SIGKILL at the end)."""
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    p = subprocess.Popen([sys.executable, "-c", _HOLDER, str(tmp_path / "r")], stdout=subprocess.PIPE,
                         env=env, text=True)
    assert p.stdout.readline().strip() == "locked"
    yield p
    p.kill()
    p.wait()


def test_a_second_writer_is_refused_naming_the_folder_and_the_holder(tmp_path, holder):
    with pytest.raises(RunError, match="in use by another run") as err:
        RunFolder(tmp_path / "r").open(CONFIG, resume=True)
    assert str(tmp_path / "r") in str(err.value) and f"PID {holder.pid}" in str(err.value)
    # a reader sees the live owner's run as running, not as died
    assert RunFolder(tmp_path / "r").status()["state"] == "running"


def test_the_same_process_cannot_open_a_folder_twice(tmp_path):
    first = RunFolder(tmp_path / "r").open(CONFIG)
    with pytest.raises(RunError, match=f"PID {os.getpid()}"):
        RunFolder(tmp_path / "r").open(CONFIG)
    first.close()
    RunFolder(tmp_path / "r").open(CONFIG, overwrite=True).close()  # released: free again


def test_a_killed_run_reads_died_and_its_lock_does_not_block(tmp_path, holder):
    """kill -9 leaves status.json at 'running' and a lock file naming a dead PID: the next open
    takes the folder, reports the run as died (from its status, step 3) and offers --resume."""
    holder.send_signal(signal.SIGKILL)
    holder.wait()
    folder = tmp_path / "r"
    assert json.loads((folder / "status.json").read_text())["state"] == "running"
    assert json.loads((folder / "run.lock").read_text())["pid"] == holder.pid
    st = RunFolder(folder).status()
    assert st["state"] == "died" and st["owner"]["pid"] == holder.pid and st["step"] == 3
    with pytest.raises(RunError, match="died at step 3") as err:
        RunFolder(folder).open(CONFIG)
    assert str(folder) in str(err.value) and "--resume" in str(err.value) and "--overwrite" in str(err.value)
    assert json.loads((folder / "status.json").read_text())["state"] == "died"  # written as found
    with RunFolder(folder).open(CONFIG, resume=True) as run:
        assert run.previous["state"] == "died"
        run.set_status("running", step=4)
        assert run.status()["state"] == "running"  # its own 'running' is alive
        assert json.loads((folder / "run.lock").read_text())["pid"] == os.getpid()


def test_leftover_temporary_files_are_removed_on_open(tmp_path):
    folder = tmp_path / "r"
    with RunFolder(folder).open(CONFIG) as run:
        run.set_status("stopped", step=1)
    # what a kill during the writes of a checkpoint and of a VTK frame leaves
    left = [_tmp_for(folder / "checkpoint.npz"), _tmp_for(folder / "vtk" / "thorax_0003.vtu")]
    mine = [folder / "notes.tmp", folder / ".keep"]  # not ours: untouched
    for p in mine:
        p.write_text("x")
    assert all(p.is_file() for p in left) and left[0].name.startswith(".checkpoint.npz.")
    with RunFolder(folder).open(CONFIG, resume=True):
        pass
    assert not any(p.exists() for p in left) and all(p.is_file() for p in mine)


def test_an_earlier_run_is_not_overwritten_without_resume_or_overwrite(tmp_path):
    folder = tmp_path / "r"
    with RunFolder(folder).open(CONFIG) as run:
        run.save_checkpoint({}, {"step": 5})
        run.set_status("stopped", step=5)
    (folder / "summary.json").write_text("{}")
    (folder / "vtk").mkdir()
    (folder / "vtk" / "thorax.pvd").write_text("")
    before = (folder / "checkpoint.npz").read_bytes()
    with pytest.raises(RunError, match="stopped at step 5") as err:
        RunFolder(folder).open({"mesh": "fine"})
    msg = str(err.value)
    assert str(folder) in msg and "--resume" in msg and "--overwrite" in msg
    assert (folder / "checkpoint.npz").read_bytes() == before
    assert json.loads((folder / "config.json").read_text()) == CONFIG
    with pytest.raises(RunError, match="exclude each other"):
        RunFolder(folder).open(CONFIG, resume=True, overwrite=True)
    # a study without checkpoints (ribs) names only --overwrite
    with pytest.raises(RunError) as err:
        RunFolder(folder).open(CONFIG, resumable=False)
    assert "--overwrite" in str(err.value) and "--resume" not in str(err.value)
    # overwrite deletes the old results (the study's outputs included), then starts afresh
    (folder / "mine.txt").write_text("kept")
    with RunFolder(folder).open({"mesh": "fine"}, overwrite=True, outputs=("summary.json", "vtk")) as run:
        assert run.previous is None
        assert not (folder / "checkpoint.npz").exists() and not (folder / "status.json").exists()
        assert not (folder / "summary.json").exists() and not (folder / "vtk").exists()
    assert (folder / "mine.txt").read_text() == "kept"
    assert json.loads((folder / "config.json").read_text()) == {"mesh": "fine"}


def test_an_out_that_cannot_be_a_folder_is_named(tmp_path):
    (tmp_path / "file").write_text("")
    with pytest.raises(RunError, match="cannot create the run folder") as err:
        RunFolder(tmp_path / "file" / "r").open(CONFIG)
    assert str(tmp_path / "file" / "r") in str(err.value)
