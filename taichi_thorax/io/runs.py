"""Run folders: resolved config, checkpoints and results, one writer at a time.

A run folder holds `config.json` (the fully resolved config), `checkpoint.npz` (the latest
solver checkpoint, replaced atomically, checked on load: io.checkpoint), result files,
`status.json` (running | stopped | finished | failed | died, with its owner's PID, host and
start time) and `run.lock` (io.runlock). `RunFolder.open` takes the folder for one run:

- a second writer is refused, naming the folder and the holder's PID;
- a status left at 'running' by a run that died (kill -9, power cut) is rewritten as 'died';
  the run stays resumable from its last checkpoint;
- temporary files of writes a kill interrupted are deleted;
- a folder that already holds a run is never reused silently: it takes `resume` (continue from
  the checkpoint) or `overwrite` (its old results are deleted first).

A crash leaves either the previous checkpoint or the new one, never half of one.
"""
from __future__ import annotations

import contextlib
import json
import shutil
import time
from pathlib import Path

import numpy as np

from ..errors import ThoraxError
from .atomic import atomic_write_json, remove_stale_temps
from .checkpoint import CheckpointError, Spec, check_arrays, config_hash, read_checkpoint, write_checkpoint
from .runlock import LockHeld, RunLock

_OWN_FILES = ("config.json", "checkpoint.npz", "status.json")


class RunError(ThoraxError, RuntimeError):
    """A run folder cannot be used as asked; the message names the folder or file and what to do."""


class RunFolder:
    """One study run's folder. `open()` it (or use it as a context manager) before writing."""

    def __init__(self, path: str | Path):
        self.path = Path(path)
        self._lock = RunLock(self.path)
        self.config_hash: str | None = None
        self.previous: dict | None = None  # the status found on open (a stale 'running' as 'died')
        self._checkpoint = None  # read and checked by open(resume=True), before the model is built

    @property
    def checkpoint_path(self) -> Path:
        return self.path / "checkpoint.npz"

    # -- taking the folder -------------------------------------------------------------------
    def open(self, config: dict, *, resume: bool = False, overwrite: bool = False,
             outputs: tuple[str, ...] = (), resumable: bool = True) -> RunFolder:
        """Lock the folder for this run and check that it may be written as asked.

        outputs: glob patterns (relative to the folder) of the study's result files and folders,
        deleted with `overwrite`. resumable: whether the study has --resume (for the messages).
        """
        if resume and overwrite:
            raise RunError(f"{self.path}: --resume and --overwrite exclude each other; choose one")
        try:
            self.path.mkdir(parents=True, exist_ok=True)
        except OSError as err:
            raise RunError(f"{self.path}: cannot create the run folder ({err.strerror or err}); "
                           "choose another --out") from None
        try:
            self._lock.acquire()
        except LockHeld as err:
            h = err.holder
            raise RunError(f"{self.path} is in use by another run (PID {h.get('pid', '?')} on "
                           f"{h.get('host', '?')}, since {h.get('started', '?')}); wait for it to end "
                           "or choose another --out") from None
        except OSError as err:
            raise RunError(f"{self._lock.path}: cannot open the lock file ({err.strerror or err})") from None
        try:
            self.previous = self._mark_dead_owner()
            remove_stale_temps(self.path)
            if overwrite:
                self._clear(outputs)
                self.previous = None
            elif not resume and (self.previous is not None or self.checkpoint_path.is_file()):
                raise RunError(self._occupied_message(resumable))
            self.write_config(config, resume=resume)
            self.config_hash = config_hash(json.loads(json.dumps(config)))
            if resume:  # a damaged or foreign checkpoint is refused now, not after minutes of setup
                self._checkpoint = self._read_checkpoint()
        except BaseException:
            self.close()
            raise
        return self

    def close(self) -> None:
        """Release the lock (status and results stay)."""
        self._lock.release()

    def __enter__(self) -> RunFolder:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def _occupied_message(self, resumable: bool) -> str:
        st = self.previous or {}
        state = st.get("state", "stopped")
        where = f" at step {st['step']}" if "step" in st else ""
        what = {"died": f"a run that died{where} (its process is gone)", "finished": "a finished run",
                "failed": f"a run that failed{where}", "unknown": "a run whose status.json is unreadable"
                }.get(state, f"a run {state}{where}")
        if resumable:
            return (f"{self.path} already holds {what}; rerun with --resume to continue it from its "
                    "checkpoint, or with --overwrite to delete its results and start again")
        return f"{self.path} already holds {what}; rerun with --overwrite to delete its results and start again"

    def _mark_dead_owner(self) -> dict | None:
        """The status as found; a 'running' whose owner is gone is rewritten as 'died'."""
        st = self.status()
        if st is not None and st.get("state") == "died" and self._read_status().get("state") == "running":
            atomic_write_json(self.path / "status.json", st)
        return st

    def _clear(self, outputs: tuple[str, ...]) -> None:
        for pattern in (*_OWN_FILES, *outputs):
            for p in self.path.glob(pattern):
                if p.is_dir() and not p.is_symlink():
                    shutil.rmtree(p)
                else:
                    with contextlib.suppress(FileNotFoundError):
                        p.unlink()

    # -- config, checkpoint, status ----------------------------------------------------------
    def write_config(self, config: dict, resume: bool = False) -> None:
        """Write config.json; on resume, refuse a config that differs from the stored one."""
        p = self.path / "config.json"
        if resume and p.is_file():
            try:
                old = json.loads(p.read_text())
            except (OSError, ValueError) as err:
                raise RunError(f"{p}: cannot be read ({err}); rerun with --overwrite to start again") from None
            if old != json.loads(json.dumps(config)):
                keys = set(old) | set(config) if isinstance(old, dict) else set(config)
                diff = sorted(k for k in keys if not isinstance(old, dict) or old.get(k) != config.get(k))
                raise RunError(f"{p}: cannot resume with a different config (keys differ: {diff}); "
                               "give the run's own --config, or use a new --out folder")
            return
        atomic_write_json(p, config)

    def save_checkpoint(self, arrays: dict[str, np.ndarray], info: dict) -> None:
        """Replace the checkpoint atomically; info (stage, step, time) goes in as JSON."""
        write_checkpoint(self.checkpoint_path, arrays, info, self.config_hash or "")

    def load_checkpoint(self, spec: Spec | None = None,
                        optional: tuple[str, ...] = ()) -> tuple[dict[str, np.ndarray], dict] | None:
        """The last checkpoint, checked against this run's config hash and `spec` (the arrays'
        names, shapes and dtypes: io.checkpoint), or None when there is none. A checkpoint that
        cannot be used raises RunError naming the file and what to do."""
        ck, self._checkpoint = self._checkpoint or self._read_checkpoint(), None
        if ck is not None and spec is not None:
            try:
                check_arrays(ck[0], spec, optional)
            except CheckpointError as err:
                raise self._bad_checkpoint(err) from None
        return ck

    def _read_checkpoint(self):
        if not self.checkpoint_path.is_file():
            return None
        try:
            return read_checkpoint(self.checkpoint_path, self.config_hash)
        except (CheckpointError, OSError) as err:
            raise self._bad_checkpoint(err) from None

    def _bad_checkpoint(self, err: Exception) -> RunError:
        return RunError(f"{self.checkpoint_path}: cannot resume from this checkpoint: {err}. Delete the file "
                        "to resume from the start, or rerun with --overwrite instead of --resume")

    def set_status(self, state: str, **extra) -> None:
        """status.json: 'running' | 'stopped' | 'finished' | 'failed', with its owner and details."""
        atomic_write_json(self.path / "status.json", {"state": state, "time": time.strftime("%Y-%m-%dT%H:%M:%S"),
                                                      "owner": self._lock.owner, **extra})

    def _read_status(self) -> dict:
        try:
            st = json.loads((self.path / "status.json").read_text())
        except (OSError, ValueError):
            return {}
        return st if isinstance(st, dict) else {}

    def status(self) -> dict | None:
        """status.json (None when there is none), where a 'running' with no live owner reads
        'died' (with `died_detected`), and an unreadable file reads 'unknown'."""
        p = self.path / "status.json"
        if not p.is_file():
            return None
        st = self._read_status() or {"state": "unknown"}
        if st.get("state") == "running" and not self._owner_alive(st.get("owner")):
            st = {**st, "state": "died", "died_detected": time.strftime("%Y-%m-%dT%H:%M:%S")}
        return st

    def _owner_alive(self, owner) -> bool:
        if self._lock.held:  # this process holds the lock: only its own 'running' is alive
            return owner == self._lock.owner
        return self._lock.held_elsewhere()
