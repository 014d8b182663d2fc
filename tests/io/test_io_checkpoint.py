"""Checkpoints are checked on load: a damaged, foreign or misshapen one is refused with a message
that names the file and what to do, and never unpickled."""
import json
import pickle
import zipfile

import numpy as np
import pytest

from taichi_thorax.io.checkpoint import FORMAT_VERSION, array_spec
from taichi_thorax.io.runs import RunError, RunFolder

CONFIG = {"mesh": "coarse", "protocol": {"settle_ms": 10.0}}
ARRAYS = {"node_x": np.zeros((5, 3), np.float32), "time": np.array(0.25), "step": np.array(7)}


def _stopped_run(folder, config=CONFIG):
    """A folder as a stopped run leaves it: config, checkpoint, status 'stopped'."""
    run = RunFolder(folder).open(config)
    run.save_checkpoint(ARRAYS, {"step": 7})
    run.set_status("stopped", step=7)
    run.close()
    return folder / "checkpoint.npz"


def _resume(folder, config=CONFIG, spec=None):
    with RunFolder(folder).open(config, resume=True) as run:
        return run.load_checkpoint(spec)


def _assert_names_file_and_fix(err, path):
    msg = str(err.value)
    assert str(path) in msg and "--overwrite" in msg and "Delete the file" in msg, msg


def test_a_good_checkpoint_round_trips_with_its_version_and_hash(tmp_path):
    ck = _stopped_run(tmp_path / "r")
    with np.load(ck, allow_pickle=False) as z:
        head = json.loads(str(z["info"]))
    assert head["format_version"] == FORMAT_VERSION and len(head["config_hash"]) == 64
    arrays, info = _resume(tmp_path / "r", spec=array_spec(ARRAYS))
    assert info == {"step": 7} and np.array_equal(arrays["node_x"], ARRAYS["node_x"])


@pytest.mark.parametrize("damage, reason", [
    ("truncated", "truncated or damaged"),
    ("random", "not a checkpoint"),
    ("empty", "empty"),
    ("pickled", "pickled objects"),
    ("no_info", "no info record"),
])
def test_a_damaged_checkpoint_is_refused_with_the_file_named(tmp_path, damage, reason):
    ck = _stopped_run(tmp_path / "r")
    data = ck.read_bytes()
    if damage == "truncated":
        ck.write_bytes(data[: len(data) // 2])
    elif damage == "random":
        ck.write_bytes(np.random.default_rng(1).bytes(4096))
    elif damage == "empty":
        ck.write_bytes(b"")
    elif damage == "pickled":  # an object array inside a valid zip: numpy would advise allow_pickle
        with zipfile.ZipFile(ck, "w") as z:
            with z.open("info.npy", "w") as f:
                np.lib.format.write_array(f, np.array([{"a": 1}], dtype=object), allow_pickle=True)
    elif damage == "no_info":
        np.savez(ck, node_x=ARRAYS["node_x"])
    with pytest.raises(RunError, match=reason) as err:
        _resume(tmp_path / "r")
    _assert_names_file_and_fix(err, ck)
    assert "allow_pickle" not in str(err.value)


def test_a_plain_pickle_is_never_loaded(tmp_path, monkeypatch):
    ck = _stopped_run(tmp_path / "r")
    ck.write_bytes(pickle.dumps({"node_x": [1, 2, 3]}))
    monkeypatch.setattr(pickle, "loads", lambda *a, **k: pytest.fail("unpickled a checkpoint"))
    with pytest.raises(RunError, match="not a checkpoint") as err:
        _resume(tmp_path / "r")
    _assert_names_file_and_fix(err, ck)


def test_a_checkpoint_of_another_run_is_refused(tmp_path):
    """Another config's checkpoint copied into this folder: its config hash gives it away."""
    _stopped_run(tmp_path / "other", {**CONFIG, "mesh": "fine"})
    ck = _stopped_run(tmp_path / "r")
    ck.write_bytes((tmp_path / "other" / "checkpoint.npz").read_bytes())
    with pytest.raises(RunError, match="another config") as err:
        _resume(tmp_path / "r")
    _assert_names_file_and_fix(err, ck)


def test_arrays_resaved_by_another_run_carry_that_runs_hash(tmp_path):
    """A checkpoint's raw info (with its version and hash) saved again by another run: the hash
    written is the saving run's, never the one inside the info."""
    ck = _stopped_run(tmp_path / "r")
    with np.load(ck, allow_pickle=False) as z:
        info = json.loads(str(z["info"]))
    with RunFolder(tmp_path / "other").open({"mesh": "fine"}) as other:
        other.save_checkpoint(ARRAYS, info)
    ck.write_bytes((tmp_path / "other" / "checkpoint.npz").read_bytes())
    with pytest.raises(RunError, match="another config") as err:
        _resume(tmp_path / "r")
    _assert_names_file_and_fix(err, ck)


def test_a_checkpoint_of_an_older_format_is_refused(tmp_path):
    ck = _stopped_run(tmp_path / "r")
    np.savez(ck, info=np.array(json.dumps({"step": 7})), **ARRAYS)  # as written before versions
    with pytest.raises(RunError, match="format version 1") as err:
        _resume(tmp_path / "r")
    _assert_names_file_and_fix(err, ck)


@pytest.mark.parametrize("change, reason", [
    ({"node_x": np.zeros((6, 3), np.float32)}, r"'node_x' is <f4 \(6, 3\).*<f4 \(5, 3\)"),
    ({"node_x": np.zeros((5, 3), np.float64)}, r"'node_x' is <f8"),
    ({"extra": np.zeros(2)}, r"unexpected \['extra'\]"),
])
def test_a_checkpoint_that_does_not_fit_the_model_is_refused(tmp_path, change, reason):
    ck = _stopped_run(tmp_path / "r")
    with RunFolder(tmp_path / "r").open(CONFIG, resume=True) as run:  # same config, other model arrays
        run.save_checkpoint({**ARRAYS, **change}, {"step": 7})
    with pytest.raises(RunError, match=reason) as err:
        _resume(tmp_path / "r", spec=array_spec(ARRAYS))
    _assert_names_file_and_fix(err, ck)
    spec = {**array_spec(ARRAYS), "history_t": ((None,), "<f8")}
    with pytest.raises(RunError, match=r"missing \['history_t'\]"):
        _resume(tmp_path / "r", spec=spec)


def test_a_missing_array_may_be_optional_and_a_growing_one_matches_any_length(tmp_path):
    _stopped_run(tmp_path / "r")
    spec = {**array_spec(ARRAYS), "snap": ((5, 3), "<f4")}
    spec["node_x"] = ((None, 3), "<f4")
    with RunFolder(tmp_path / "r").open(CONFIG, resume=True) as run:
        arrays, _ = run.load_checkpoint(spec, optional=("snap",))
    assert "snap" not in arrays
