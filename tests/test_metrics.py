"""Run metrics on small synthetic timeseries whose answers are known by construction."""

from __future__ import annotations

import numpy as np
import pytest

from mobets import metrics
from mobets.timeseries import FIELDS, LOOP, Timeseries, read_csv

THRESHOLD = 1.0  # mm


def synthetic(ee_mm, mp_mm=None, tau=None, x3_hat=None, f=None, dt=0.1):
    """A timeseries with the given end-effector error along X and platform error along y_v."""
    ee_mm = np.asarray(ee_mm, dtype=float)
    n = len(ee_mm)
    ts = Timeseries.allocate(n)
    ts.t[:] = np.arange(n) * dt
    c = ts.columns
    c["P_d"][:] = [1.5, 0.0, 0.455, 0.0]
    c["P_e"][:] = c["P_d"]
    c["P_e"][:, 0] += 1e-3 * ee_mm
    c["pose_d"][:] = [1.0, 0.0, 0.0]
    c["pose"][:] = c["pose_d"]
    if mp_mm is not None:
        c["pose"][:, 1] += 1e-3 * np.asarray(mp_mm, dtype=float)
    # a heading error must not count: mp is x_v, y_v only
    c["pose"][:, 2] += 0.3
    c["theta_d"][:] = 0.0
    c["theta"][:] = 0.0
    c["tau"][:] = 0.0 if tau is None else tau
    if x3_hat is not None:
        c["x3_hat"][:] = x3_hat
    c["f"][:] = 0.0 if f is None else f
    ts.rows = n
    return ts


def tracking(ts):
    return metrics.run_metrics(ts, THRESHOLD)["tracking"]


# --- convergence time -----------------------------------------------------------------------


def test_convergence_time_is_when_the_error_stays_below():
    t = np.arange(8) * 0.5
    # dips below at t = 1.0, goes back above at 1.5, stays below from 2.0
    err = np.array([5.0, 2.0, 0.5, 1.5, 0.9, 0.2, 0.1, 0.3])
    assert metrics.convergence_time(t, err, THRESHOLD) == 2.0


def test_convergence_time_none_if_it_ends_above():
    t = np.arange(5) * 0.5
    assert metrics.convergence_time(t, np.array([5.0, 0.1, 0.1, 0.1, 2.0]), THRESHOLD) is None
    # the threshold itself is not "below"
    assert metrics.convergence_time(t, np.array([5.0, 0.1, 0.1, 0.1, 1.0]), THRESHOLD) is None


def test_convergence_time_is_the_start_if_always_below():
    t = 3.0 + np.arange(5) * 0.5
    assert metrics.convergence_time(t, np.full(5, 0.2), THRESHOLD) == 3.0


def test_convergence_time_on_the_last_sample():
    t = np.arange(4) * 0.5
    assert metrics.convergence_time(t, np.array([3.0, 3.0, 3.0, 0.5]), THRESHOLD) == 1.5


# --- tracking --------------------------------------------------------------------------------


def test_tracking_metrics():
    ee = [4.0, 3.0, 0.6, 0.8, 0.2, 0.4]
    mp = [9.0, 7.0, 0.3, 0.25, 0.1, 0.05]
    m = tracking(synthetic(ee, mp_mm=mp))
    assert m["convergence_time_s"] == pytest.approx(0.2)
    assert m["converged"] is True
    assert m["ee_rms_mm"] == pytest.approx(np.sqrt(np.mean(np.square(ee))))  # whole run, transient included
    assert m["ee_max_mm_after_convergence"] == pytest.approx(0.8)
    assert m["mp_max_mm"] == pytest.approx(0.3)
    assert m["joint_rms_rad"] == [0.0] * 5


def test_steady_error_starts_a_second_after_convergence():
    # dt 0.25 s: converged at 0.5 s (0.9 mm, just under the threshold), steady from 1.5 s
    ee = [4.0, 2.0, 0.9, 0.7, 0.5, 0.4, 0.3, 0.1, 0.2, 0.3]
    m = tracking(synthetic(ee, dt=0.25))
    assert m["convergence_time_s"] == pytest.approx(0.5)
    steady = m["steady"]
    assert steady["from_s"] == pytest.approx(1.5)
    window = [0.3, 0.1, 0.2, 0.3]  # t = 1.5, 1.75, 2.0, 2.25
    assert steady["rms_mm"] == pytest.approx(np.sqrt(np.mean(np.square(window))))
    assert steady["max_mm"] == pytest.approx(0.3)
    assert m["ee_max_mm_after_convergence"] == pytest.approx(0.9)  # the old key, kept, near the threshold


def test_steady_error_is_null_without_convergence_or_without_the_window():
    never = tracking(synthetic([0.5, 0.2, 3.0, 2.0]))["steady"]
    assert never == {"from_s": None, "rms_mm": None, "max_mm": None}
    short = tracking(synthetic([3.0, 0.5, 0.4, 0.3], dt=0.25))["steady"]  # converged at 0.25, ends at 0.75
    assert short["from_s"] == pytest.approx(1.25) and short["rms_mm"] is None and short["max_mm"] is None


def test_tracking_uses_the_3d_distance_and_ignores_phi():
    ts = synthetic([0.0] * 4)
    ts.columns["P_e"][:, 1] += 3e-3  # 3 mm in Y
    ts.columns["P_e"][:, 2] += 4e-3  # 4 mm in Z
    ts.columns["P_e"][:, 3] += 1.0  # orientation is not a distance
    m = tracking(ts)
    assert m["ee_rms_mm"] == pytest.approx(5.0)
    assert m["convergence_time_s"] is None


def test_maxima_over_the_whole_run_when_never_converged():
    m = tracking(synthetic([0.5, 0.2, 3.0, 2.0], mp_mm=[6.0, 0.1, 0.1, 0.1]))
    assert m["convergence_time_s"] is None and m["converged"] is False
    assert m["ee_max_mm_after_convergence"] == pytest.approx(3.0)
    assert m["mp_max_mm"] == pytest.approx(6.0)


def test_joint_rms_per_joint():
    ts = synthetic([0.0] * 4)
    ts.columns["theta"][:, 2] = [0.1, -0.1, 0.1, -0.1]
    ts.columns["theta"][:, 4] = [0.0, 0.0, 0.0, 0.2]
    assert tracking(ts)["joint_rms_rad"] == pytest.approx([0.0, 0.0, 0.1, 0.0, 0.1])


def test_only_the_filled_rows_count():
    ts = synthetic([5.0, 0.1, 0.1, 7.0, 7.0])
    ts.rows = 3  # as after an interrupted run
    m = tracking(ts)
    assert m["convergence_time_s"] == pytest.approx(0.1)
    assert m["ee_rms_mm"] == pytest.approx(np.sqrt((25 + 0.01 + 0.01) / 3))


# --- control effort --------------------------------------------------------------------------


def test_chattering_is_rms_of_torque_differences():
    tau = np.zeros((5, 5))
    tau[:, 0] = [1.0, -1.0, 1.0, -1.0, 1.0]  # switches by 2 every period
    tau[:, 1] = [0.0, 1.0, 2.0, 3.0, 4.0]  # a ramp: steady 1 per period
    tau[:, 2] = 3.0  # constant: no chattering, however large
    tau[:, 3] = [0.0, 0.0, 0.0, 0.0, 4.0]
    c = metrics.run_metrics(synthetic([0.1] * 5, tau=tau), THRESHOLD)["control"]
    assert c["chattering"] == pytest.approx([2.0, 1.0, 0.0, 2.0, 0.0])  # last: sqrt(16 / 4)
    assert c["torque_rms"] == pytest.approx([np.sqrt(5 / 5), np.sqrt(30 / 5), 3.0, np.sqrt(16 / 5), 0.0])


def test_chattering_of_a_single_row_is_zero():
    c = metrics.run_metrics(synthetic([0.1], tau=np.ones((1, 5))), THRESHOLD)["control"]
    assert c["chattering"] == [0.0] * 5


# --- the observer ----------------------------------------------------------------------------


def test_disturbance_error_after_convergence():
    ee = [5.0, 5.0, 0.5, 0.5, 0.5]  # converged at t = 0.2
    f = np.tile([1.0, -2.0, 0.0, 2.0, 1.0], (5, 1))
    x3 = f.copy()
    x3[:2] += 100.0  # the transient is excluded
    x3[2:, 0] += 1.0  # afterwards, off by 1 on one joint
    e = metrics.run_metrics(synthetic(ee, x3_hat=x3, f=f), THRESHOLD)["eso"]
    # RMS over all joints and rows: err^2 mean = 1/5, f^2 mean = 10/5
    assert e["disturbance_rel_rms_error"] == pytest.approx(np.sqrt((1 / 5) / (10 / 5)))


def test_disturbance_error_over_the_whole_run_when_never_converged():
    f = np.ones((3, 5))
    x3 = f + np.array([[1.0], [0.0], [0.0]])
    e = metrics.run_metrics(synthetic([5.0, 5.0, 5.0], x3_hat=x3, f=f), THRESHOLD)["eso"]
    assert e["disturbance_rel_rms_error"] == pytest.approx(np.sqrt(1 / 3))


def test_perfect_estimate_scores_zero():
    f = np.tile([1.0, 2.0, 3.0, 4.0, 5.0], (4, 1))
    e = metrics.run_metrics(synthetic([0.1] * 4, x3_hat=f, f=f), THRESHOLD)["eso"]
    assert e["disturbance_rel_rms_error"] == 0.0


def test_no_disturbance_metric_without_an_observer():
    ts = synthetic([0.1] * 4, f=np.ones((4, 5)))
    assert np.isnan(ts["x3_hat"]).all()
    assert metrics.run_metrics(ts, THRESHOLD)["eso"]["disturbance_rel_rms_error"] is None


# --- CSV -------------------------------------------------------------------------------------


def test_csv_round_trip(tmp_path):
    rng = np.random.default_rng(7)
    n = 6
    ts = Timeseries.allocate(n + 3)  # spare rows must not be written
    ts.t[:n] = np.arange(n) * 0.002
    for k, v in FIELDS.items():
        ts.columns[k][:n] = rng.normal(size=(n, len(v))) * 10 ** rng.uniform(-4, 2)
    ts.columns["x3_hat"][:n] = np.nan  # as written by NFTSM
    ts.rows = n
    path = tmp_path / "run.csv"
    ts.write_csv(path)
    back = read_csv(path)
    assert back.rows == n
    units, header = path.read_text().splitlines()[:2]
    assert header.split(",") == ts.header()
    assert units.removeprefix("# units: ").split(",") == ts.units() and len(ts.units()) == len(ts.header())
    # written with 9 significant digits
    np.testing.assert_allclose(back.time, ts.time, rtol=1e-8, atol=1e-15)
    assert set(back.columns) == set(FIELDS)
    for k in FIELDS:
        assert back[k].shape == ts[k].shape
        np.testing.assert_allclose(back[k], ts[k], rtol=1e-8, atol=0, equal_nan=True)
    # the metrics of a run read back are those of the run
    a, b = metrics.run_metrics(back, THRESHOLD)["control"], metrics.run_metrics(ts, THRESHOLD)["control"]
    for k in ("torque_rms", "chattering"):
        assert a[k] == pytest.approx(b[k], rel=1e-7)


def test_csv_single_row(tmp_path):
    ts = synthetic([0.3])
    path = tmp_path / "one.csv"
    ts.write_csv(path)
    back = read_csv(path)
    assert back.rows == 1
    np.testing.assert_allclose(back["P_e"], ts["P_e"], rtol=1e-8)


def _drop_column(path, name: str) -> None:
    lines = path.read_text().splitlines()
    header = next(line for line in lines if not line.startswith("#"))  # after the units line
    at = header.split(",").index(name)
    path.write_text("\n".join(",".join(c for i, c in enumerate(line.split(",")) if i != at) for line in lines) + "\n")


@pytest.mark.parametrize("added", [("loop_skipped", "loop_hold"), ("loop_hold",)])
def test_csv_of_a_run_from_before_the_later_loop_columns_reads_them_as_unknown(tmp_path, added):
    """Runs written before `loop_skipped` (and `loop_hold`) read back with those NaN, the rest as written."""
    ts = synthetic([0.3, 0.4, 0.5])
    ts.columns["loop"][:3] = [[1e-4, 1, 0, 1.0], [2e-4, 1, 2, 3.2], [3e-4, 0, 0, 0.8]]
    path = tmp_path / "old.csv"
    ts.write_csv(path)
    for name in added:
        _drop_column(path, name)
    back = read_csv(path)
    lost = [LOOP.index(name.removeprefix("loop_")) for name in added]
    kept = [i for i in range(len(LOOP)) if i not in lost]
    assert np.isnan(back["loop"][:, lost]).all()
    np.testing.assert_allclose(back["loop"][:, kept], ts["loop"][:, kept], rtol=1e-8)


def test_csv_without_a_column_every_run_has_is_refused(tmp_path):
    ts = synthetic([0.3, 0.4])
    path = tmp_path / "damaged.csv"
    ts.write_csv(path)
    _drop_column(path, "theta_2")
    with pytest.raises(KeyError, match="theta_2"):
        read_csv(path)
