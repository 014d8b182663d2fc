"""The VTK series keeps exact frame times, so a resume keeps the frame at its checkpoint's time."""
import numpy as np
import pytest

from taichi_thorax.io.vtk import VtkSeries, VtkSeriesError

TETS = np.array([[0, 1, 2, 3]])
X = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], float)


def _series(folder, times):
    v = VtkSeries(folder, "s", TETS)
    for t in times:
        v.write(t, X, {"displacement_m": np.zeros((4, 3))})
    return v


def test_frame_times_read_back_exactly_and_the_checkpoint_frame_stays(tmp_path):
    t_ck = 0.0051664161456263  # a checkpoint's time, taken a step past the 5 ms grid point
    _series(tmp_path, [0.0, t_ck, t_ck + 3e-4])
    again = VtkSeries(tmp_path, "s", TETS)
    assert [t for t, _ in again.frames] == [0.0, t_ck, t_ck + 3e-4]  # no rounding to 9 digits
    again.truncate_after(t_ck, tol_s=0.25 * 3e-4)
    assert [f for _, f in again.frames] == ["s_0000.vtu", "s_0001.vtu"]
    assert "s_0002" not in (tmp_path / "s.pvd").read_text()


def test_a_series_written_with_9_digit_times_keeps_the_frame_rounded_above(tmp_path):
    t_ck = 0.0051664161456263
    _series(tmp_path, [0.0, t_ck])
    pvd = tmp_path / "s.pvd"
    pvd.write_text(pvd.read_text().replace(repr(t_ck), f"{t_ck:.9g}"))  # as older versions wrote it
    assert float(f"{t_ck:.9g}") > t_ck
    v = VtkSeries(tmp_path, "s", TETS)
    v.truncate_after(t_ck, tol_s=0.25 * 3e-4)
    assert len(v.frames) == 2


def test_the_series_stops_at_the_first_missing_file_and_refills_that_slot(tmp_path):
    _series(tmp_path, [0.0, 0.1, 0.2])
    (tmp_path / "s_0001.vtu").unlink()
    v = VtkSeries(tmp_path, "s", TETS)
    assert [f for _, f in v.frames] == ["s_0000.vtu"]
    assert v.write(0.1, X, {"displacement_m": np.zeros((4, 3))}).name == "s_0001.vtu"


def test_a_damaged_pvd_is_named(tmp_path):
    (tmp_path / "s.pvd").write_bytes(b"\x00\xffnot xml")
    with pytest.raises(VtkSeriesError) as err:
        VtkSeries(tmp_path, "s", TETS)
    assert str(tmp_path / "s.pvd") in str(err.value) and "--overwrite" in str(err.value)
