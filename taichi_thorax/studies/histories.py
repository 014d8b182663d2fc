"""histories.csv: one row per sample of a study's run, every quantity in the unit its column
name ends with (`_s`, `_mm`, `_deg`, `_ml`, `_J`, `_N`, `_m2`; `energy_balance_error` is a ratio).

Columns, in this order: `time_s`, `stage`, what the study measures at its landmarks (the
breathing study's markers, the chest wall's compartments `rcp_volume_ml`, `rca_volume_ml`,
`abdomen_volume_ml` (studies.compartments; empty while settling) and the T8 centre's
`T8_dx_mm`..`T8_dz_mm`; the rib experiment's landmarks and angles: `displacement_columns` and
the study's own), then what `SolverLog` gathers at each sample:

    <part>_volume_ml                volume of each compartment part (COMPARTMENTS) the mesh has;
                                    empty while settling (the recorder skips the sums there)
    energy_time_s                   time of the energy check the energies are from (the solver
                                    measures them every `check_every` steps, not at each sample)
    energy_<term>_J                 each stored energy (kinetic, strain, gravity, the terms' own)
    dissipated_<term>_J             each dissipated or worked energy since the last rebase
    energy_total_J, energy_balance_error   their sum and |E - E_0| / scale (EnergyReport)
    contact_normal_force_N, contact_area_m2  the skin's contact with the mattress, if any
    muscle_<set>_force_N            each muscle set's summed spring tension, if any

A value that is not known at a sample (no energy check yet, a volume while settling) is an empty
field. The recorder keeps the log in its checkpoints, so a resumed run writes the same file as
an uninterrupted one.
"""
from __future__ import annotations

import csv
import io
import math

import numpy as np

from ..solver.fields import State
from .markers import lung_volume as tets_volume  # the summed volume of any tets

# the parts whose volume the history records: the enclosed organs whose volume breathing changes
COMPARTMENTS = ("lung", "viscera")


def compartment_tets(mesh) -> dict[str, np.ndarray]:
    """{part: (k, 4) i64 tet nodes} of the COMPARTMENTS that `mesh` has tets of."""
    out = {}
    for p in COMPARTMENTS:
        if p in mesh.part_names:
            tets = np.asarray(mesh.tet_nodes[mesh.tet_part == mesh.part_id(p)], np.int64)
            if len(tets):
                out[p] = tets
    return out


def energy_names(solver) -> tuple[list[str], list[str]]:
    """(stored, dissipated) energy keys of the solver's reports (EnergyReport), in their order."""
    stored, dissipated = list(State.MEASURED), list(State.ACCUMULATED)
    parts = [*solver.terms, *([solver.bodies] if solver.bodies is not None else [])]
    for t in parts:
        stored += [k for k in t.energy_stored() if k not in stored]
        dissipated += [k for k in t.energy_dissipated() if k not in dissipated]
    return stored, dissipated


class SolverLog:
    """The solver's figures at each sample (module docstring): stage_codes (k,) i32 index into
    `stage_names`; rows (k, n_columns) f64, in the units of `columns`.

    asm: the assembled run (studies.assemble.Assembled); stage_names: the study's stages;
    compartments: {part: (m, 4) tets} whose volumes are logged (compartment_tets).
    """

    def __init__(self, asm, stage_names: tuple[str, ...], compartments: dict[str, np.ndarray] | None = None):
        self.asm, self.s = asm, asm.solver
        self.stage_names = tuple(stage_names)
        self.compartments = dict(compartments or {})
        self.stored, self.dissipated = energy_names(self.s)
        mus = asm.muscles
        self.set_names = tuple(mus.mus.set_names) if mus is not None else ()
        self.columns = tuple(
            [f"{p}_volume_ml" for p in self.compartments] + ["energy_time_s"]
            + [f"energy_{k}_J" for k in self.stored] + [f"dissipated_{k}_J" for k in self.dissipated]
            + ["energy_total_J", "energy_balance_error"]
            + (["contact_normal_force_N", "contact_area_m2"] if asm.contact is not None else [])
            + [f"muscle_{n}_force_N" for n in self.set_names])
        self.n_forces = (2 if asm.contact is not None else 0) + len(self.set_names)
        self.stage_codes: list[int] = []
        self.rows: list[np.ndarray] = []
        # what a resumed run cannot read from its solver before it steps (restore)
        self._energy_restored: dict | None = None
        self._forces_restored: tuple[int, np.ndarray] | None = None

    # ----------------------------------------------------------------- one sample
    def sample(self, stage: str, x: np.ndarray, volumes: bool | dict = True) -> dict[str, float]:
        """Append the row of this sample (x: (n_nodes, 3) f64 [m] the positions); volumes=False
        leaves the volumes empty, a dict {part: [m^3]} gives them as measured already (the
        breathing study's device sums, breathe_record.SampleVolumes). Returns the compartments'
        volumes [m^3] (NaN when skipped)."""
        if isinstance(volumes, dict):
            vol = {p: float(volumes[p]) for p in self.compartments}
        else:
            vol = {p: (tets_volume(x, t) if volumes else math.nan) for p, t in self.compartments.items()}
        row = [v * 1e6 for v in vol.values()] + self._energies()
        row += list(self._forces(x))
        self.stage_codes.append(self.stage_names.index(stage))
        self.rows.append(np.asarray(row, np.float64))
        return vol

    @property
    def last_energy(self) -> dict | None:
        """The solver's last energy report as a dict, or the one saved with the checkpoint: the
        solver's checkpoint does not hold its last report, so a resumed run has none until its
        first check, and the saved one is what an uninterrupted run still sees."""
        rep = self.s.last_energy
        return rep.as_dict() if rep is not None else self._energy_restored

    def _energies(self) -> list[float]:
        d = self.last_energy
        if d is None:
            return [math.nan] * (3 + len(self.stored) + len(self.dissipated))
        return ([float(d["time_s"])] + [float(d["stored_J"].get(k, math.nan)) for k in self.stored]
                + [float(d["dissipated_J"].get(k, math.nan)) for k in self.dissipated]
                + [float(d["total_J"]), float(d["balance_error"])])

    def _forces(self, x: np.ndarray | None = None) -> np.ndarray:
        """Contact normal force [N] and area [m^2], each set's tension [N], of the last force pass."""
        s = self.s
        if self._forces_restored is not None:
            step, values = self._forces_restored
            if step == s.state.step:
                # the force pass's outputs are not in the checkpoint (its next step recomputes
                # them): right after a resume they are zero, so the saved ones stand in
                return values.copy()
            self._forces_restored = None
        out = []
        if self.asm.contact is not None:
            out += list(self.asm.contact.force_and_area("skin", x))
        if self.set_names:
            mus = self.asm.muscles
            f = mus.muscle_force.to_numpy()[:mus.n_muscles].astype(np.float64)  # outputs()["muscle_force"] alone
            out += list(np.bincount(mus.mus.muscle_set, weights=f, minlength=len(self.set_names))[:len(self.set_names)])
        return np.asarray(out, np.float64)

    # ----------------------------------------------------------------- results
    def stages(self) -> list[str]:
        return [self.stage_names[c] for c in self.stage_codes]

    def table(self) -> dict[str, np.ndarray]:
        """{column: (k,) f64} in column order."""
        rows = np.asarray(self.rows, np.float64).reshape(-1, len(self.columns))
        return {c: rows[:, j] for j, c in enumerate(self.columns)}

    # ----------------------------------------------------------------- checkpoints
    def arrays(self) -> dict[str, np.ndarray]:
        return {"history_stage": np.asarray(self.stage_codes, np.int32),
                "history_values": np.asarray(self.rows, np.float64).reshape(-1, len(self.columns))}

    def array_spec(self) -> dict:
        return {"history_stage": ((None,), "<i4"), "history_values": ((None, len(self.columns)), "<f8")}

    def optional_arrays(self) -> tuple[str, ...]:
        # checkpoints written before the log existed resume too (their earlier rows stay empty)
        return ("history_stage", "history_values")

    def info(self) -> dict:
        """The last energy report and the last force pass's outputs at the checkpoint's step."""
        return {"history_energy": self.last_energy,
                "history_forces": {"step": int(self.s.state.step), "values": self._forces().tolist()}}

    def restore(self, arrays: dict, info: dict, stages: list[str]) -> None:
        """Load the log of a checkpoint; `stages`: the stage of each earlier sample, for a
        checkpoint without the log (its values stay NaN)."""
        if "history_values" in arrays and "history_stage" in arrays:
            self.stage_codes = [int(c) for c in arrays["history_stage"]]
            self.rows = list(np.asarray(arrays["history_values"], np.float64))
        else:
            self.stage_codes = [self.stage_names.index(st) for st in stages]
            self.rows = [np.full(len(self.columns), math.nan) for _ in stages]
        self._energy_restored = info.get("history_energy")
        forces = info.get("history_forces")
        if forces is not None and len(forces["values"]) == self.n_forces:
            self._forces_restored = (int(forces["step"]), np.asarray(forces["values"], np.float64))


def displacement_columns(names, x: np.ndarray, x_ref: np.ndarray) -> dict[str, np.ndarray]:
    """{<name>_dx_mm, _dy_mm, _dz_mm: (k,)}: x (k, n, 3) [m] the positions of n points at k
    samples, x_ref (n, 3) [m] their reference positions; names: n column prefixes."""
    d = (np.asarray(x, np.float64) - np.asarray(x_ref, np.float64)) * 1e3
    return {f"{n}_d{c}_mm": d[:, i, j] for i, n in enumerate(names) for j, c in enumerate("xyz")}


def history_csv(times, stages: list[str], columns: dict[str, np.ndarray]) -> str:
    """The CSV text: time_s (exact, as repr), stage, then `columns` (8 significant digits; NaN
    as an empty field)."""
    times = np.asarray(times, np.float64)
    for name, v in columns.items():
        if len(v) != len(times):
            raise ValueError(f"history column {name!r} has {len(v)} rows, the times {len(times)}")
    if len(stages) != len(times):
        raise ValueError(f"the history has {len(stages)} stages for {len(times)} times")
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["time_s", "stage", *columns])
    values = np.column_stack([np.asarray(v, np.float64) for v in columns.values()]) if columns \
        else np.zeros((len(times), 0))
    for t, st, row in zip(times, stages, values):
        w.writerow([repr(float(t)), st, *("" if not np.isfinite(v) else f"{v:.8g}" for v in row)])
    return buf.getvalue()
