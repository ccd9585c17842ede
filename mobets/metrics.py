"""What a run achieved, computed from its timeseries: tracking, control effort, ESO.

Definitions (docs/metrics.md says the same):
- end-effector error: |P_e - P_d| over X, Y, Z, in mm, from the true state;
- ee_rms_mm: its RMS over the whole run, transient included, so it rewards converging fast;
- convergence_time_s: the first time after which the error stays below the threshold until
  the end (null if it never does);
- ee_max_mm_after_convergence, ee_rms_mm_after_convergence, mp_max_mm (platform x_v, y_v
  error): maximum, RMS and maximum from the convergence time on (the whole run if it never
  converged);
- steady: {from_s, rms_mm, max_mm}, from STEADY_AFTER_S after the convergence time to the
  end: the error once the approach to the threshold is over (the max after convergence is
  close to the threshold by construction); nulls when the run never converged or ended
  before that;
- joint_rms_rad: RMS of theta - theta_d per joint, over the whole run;
- torque_rms: RMS of the torque per joint; chattering: RMS of the torque's first difference,
  in N m per control period, per joint;
- disturbance_rel_rms_error: RMS(x3_hat - f) / RMS(f) over all joints after convergence;
  null without an ESO.
"""

from __future__ import annotations

import numpy as np

from mobets.timeseries import Timeseries


def _rms(x: np.ndarray, axis=None) -> np.ndarray:
    return np.sqrt(np.mean(np.square(x), axis=axis))


def convergence_time(t: np.ndarray, error: np.ndarray, threshold: float) -> float | None:
    """First time after which error < threshold holds to the end; None if it never does."""
    above = np.flatnonzero(error >= threshold)
    if len(above) == 0:
        return float(t[0])
    last = above[-1]
    return None if last == len(t) - 1 else float(t[last + 1])


STEADY_AFTER_S = 1.0  # the steady window starts this long after convergence


def steady_metrics(t: np.ndarray, ee_mm: np.ndarray, convergence_time_s: float | None) -> dict:
    """The error from STEADY_AFTER_S after convergence to the end (nulls if there is none)."""
    if convergence_time_s is None:
        return {"from_s": None, "rms_mm": None, "max_mm": None}
    start = convergence_time_s + STEADY_AFTER_S
    window = t >= start - 1e-9
    if not window.any():
        return {"from_s": start, "rms_mm": None, "max_mm": None}
    return {"from_s": float(start), "rms_mm": float(_rms(ee_mm[window])), "max_mm": float(ee_mm[window].max())}


def tracking_metrics(ts: Timeseries, threshold_mm: float) -> dict:
    t = ts.time
    ee = 1e3 * np.linalg.norm(ts["P_e"][:, :3] - ts["P_d"][:, :3], axis=1)
    mp = 1e3 * np.linalg.norm(ts["pose"][:, :2] - ts["pose_d"][:, :2], axis=1)
    tc = convergence_time(t, ee, threshold_mm)
    after = t >= tc if tc is not None else np.ones_like(t, dtype=bool)
    return {
        "ee_rms_mm": float(_rms(ee)),
        "ee_max_mm_after_convergence": float(ee[after].max()),
        "ee_rms_mm_after_convergence": float(_rms(ee[after])),
        "convergence_time_s": tc,
        "converged": tc is not None,
        "joint_rms_rad": _rms(ts["theta"] - ts["theta_d"], axis=0).tolist(),
        "mp_max_mm": float(mp[after].max()),
        "steady": steady_metrics(t, ee, tc),
    }


def control_metrics(ts: Timeseries) -> dict:
    tau = ts["tau"]
    return {
        "torque_rms": _rms(tau, axis=0).tolist(),
        "chattering": _rms(np.diff(tau, axis=0), axis=0).tolist() if len(tau) > 1 else [0.0] * tau.shape[1],
    }


def eso_metrics(ts: Timeseries, convergence_time_s: float | None) -> dict:
    x3, f = ts["x3_hat"], ts["f"]
    if np.isnan(x3).all() or np.isnan(f).all():
        return {"disturbance_rel_rms_error": None}
    after = ts.time >= (convergence_time_s if convergence_time_s is not None else ts.time[0])
    err, ref = x3[after] - f[after], f[after]
    return {"disturbance_rel_rms_error": float(_rms(err) / _rms(ref)) if _rms(ref) > 0 else None}


def run_metrics(ts: Timeseries, threshold_mm: float) -> dict:
    tracking = tracking_metrics(ts, threshold_mm)
    return {
        "tracking": tracking,
        "control": control_metrics(ts),
        "eso": eso_metrics(ts, tracking["convergence_time_s"]),
    }
