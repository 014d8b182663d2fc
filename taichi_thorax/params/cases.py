"""One case of a parameter study: a normal run folder under `<study folder>/cases/<name>`.

The case folder holds `case.toml`, the complete config of the case (the base config with the
case's values), so `thorax <study> --config <folder>/case.toml --out <folder> --resume` continues
it by hand. `run_case` is what a worker runs: it reuses a finished case's summary, resumes a
stopped or killed one from its checkpoint (a study without checkpoints starts again), and turns
a failure of the case itself (a blow-up, a bad value) into a 'failed' result instead of an error,
so one bad corner of a parameter space does not stop the study.
"""
from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any

from ..config import parse_config
from ..errors import ThoraxError
from ..io.atomic import atomic_write_text

CASE_FILE = "case.toml"


def case_toml(cfg) -> str:
    """The case's config as TOML that loads back into the same config (None values are left out:
    TOML has no null; a None that is not the default cannot be written and is an error)."""
    import tomli_w

    def strip(node):
        if isinstance(node, dict):
            return {k: strip(v) for k, v in node.items() if v is not None}
        if isinstance(node, (list, tuple)):
            return [strip(v) for v in node]
        return node

    data = strip(cfg.editable_dict())
    text = tomli_w.dumps(data)
    if parse_config(type(cfg), data, CASE_FILE) != cfg:
        from ..config import ConfigError

        raise ConfigError("this case's config sets a value to none where the default is not none, which a TOML "
                          "case file cannot hold")
    return text


def _prepare(kind, folder: Path) -> tuple[bool, bool, dict | None]:
    """(resume, overwrite, finished summary) for a case folder as found."""
    status, summary = folder / "status.json", folder / "summary.json"
    try:
        state = json.loads(status.read_text()).get("state") if status.is_file() else None
    except (OSError, ValueError):
        state = "unknown"
    if state == "finished" and summary.is_file():
        try:
            return False, False, json.loads(summary.read_text())
        except (OSError, ValueError):
            pass
    if state is None and not (folder / "checkpoint.npz").is_file():
        return False, False, None
    if kind.resumable and (folder / "checkpoint.npz").is_file():
        return True, False, None
    return False, True, None


def run_case(kind_name: str, cfg, folder: str | Path, threads: int = 1) -> dict:
    """Run one case into `folder`; returns {'status', 'summary' | 'error', 'segments', 'wall_s'}.

    threads: Taichi CPU threads. Each case starts on a fresh Taichi runtime (this is an entry
    point): a process runs case after case, and in one runtime every case's fields would stay
    allocated and each new set of fields misses Taichi's offline kernel cache (measured: a compile
    of about 2.5 s per case for a 96-tet block after the sixth case, against none when fresh)."""
    from ..solver import init_taichi, reset_taichi
    from ..studies.kinds import study_kind

    kind, folder = study_kind(kind_name), Path(folder)
    t0 = time.perf_counter()
    try:
        folder.mkdir(parents=True, exist_ok=True)
        resume, overwrite, done = _prepare(kind, folder)
        if done is not None:
            return {"status": "finished", "summary": done, "reused": True, "wall_s": 0.0,
                    "segments": done.get("timing", {}).get("segments", 1)}
        atomic_write_text(folder / CASE_FILE, case_toml(cfg))
        if kind.check is not None:
            kind.check(cfg, str(folder / CASE_FILE))
        from ..solver import _INITIALISED

        if _INITIALISED:
            reset_taichi()
        else:
            init_taichi("cpu", threads)
        summary = kind.run(cfg, folder, resume, overwrite)
    except ThoraxError as err:  # the case's own failure: recorded, the study goes on
        return {"status": "failed", "error": str(err).splitlines()[0][:500], "wall_s": time.perf_counter() - t0}
    return {"status": "finished", "summary": summary, "reused": False, "wall_s": time.perf_counter() - t0,
            "segments": summary.get("timing", {}).get("segments", 1)}


def worker_run_case(kind_name: str, cfg_data: dict[str, Any], folder: str, threads: int) -> dict:
    """`run_case` as a Dask task: the config travels as plain data and is validated again in
    the worker's process (which has its own Taichi runtime)."""
    from ..studies.kinds import study_kind

    cfg = parse_config(study_kind(kind_name).config, cfg_data, str(Path(folder) / CASE_FILE))
    return run_case(kind_name, cfg, folder, threads)
