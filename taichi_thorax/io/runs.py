"""Run folders: resolved config, checkpoints and results, all written atomically.

A run folder holds `config.json` (the fully resolved config), `checkpoint.npz` (the latest
solver checkpoint, replaced atomically), result files and `status.json`, which says whether the
run finished. A crash leaves either the previous checkpoint or the new one, never half of one.
"""
from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

from .atomic import atomic_write_json, atomic_write_npz


class RunError(RuntimeError):
    """A run folder cannot be used as asked (e.g. resume with another config)."""


class RunFolder:
    """One study run's folder."""

    def __init__(self, path: str | Path):
        self.path = Path(path)
        self.path.mkdir(parents=True, exist_ok=True)

    @property
    def checkpoint_path(self) -> Path:
        return self.path / "checkpoint.npz"

    def write_config(self, config: dict, resume: bool = False) -> None:
        """Write config.json; on resume, refuse a config that differs from the stored one."""
        p = self.path / "config.json"
        if resume and p.is_file():
            old = json.loads(p.read_text())
            if old != json.loads(json.dumps(config)):
                diff = sorted(k for k in set(old) | set(config) if old.get(k) != config.get(k))
                raise RunError(f"{p}: cannot resume with a different config (keys differ: {diff}); "
                               "use a new --out folder or the same config")
            return
        atomic_write_json(p, config)

    def save_checkpoint(self, arrays: dict[str, np.ndarray], info: dict) -> None:
        """Replace the checkpoint atomically; info (stage, step, time) goes in as JSON."""
        atomic_write_npz(self.checkpoint_path, compressed=False, info=np.array(json.dumps(info)), **arrays)

    def load_checkpoint(self) -> tuple[dict[str, np.ndarray], dict] | None:
        """The last checkpoint, or None when there is none."""
        if not self.checkpoint_path.is_file():
            return None
        with np.load(self.checkpoint_path, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files if k != "info"}
            info = json.loads(str(z["info"]))
        return arrays, info

    def set_status(self, state: str, **extra) -> None:
        """status.json: 'running' | 'finished' | 'failed', with a time stamp and details."""
        atomic_write_json(self.path / "status.json", {"state": state, "time": time.strftime("%Y-%m-%dT%H:%M:%S"),
                                                      **extra})

    def status(self) -> dict | None:
        p = self.path / "status.json"
        return json.loads(p.read_text()) if p.is_file() else None
