"""A real-time loop's delays: played by lock-step (--latency-ms), and compensated by the loop.

Lock-step with delays is the deterministic stand-in of a real-time run: the servos'
state READ ms old at each tick, each torque acting WRITE ms after it, every cycle. The
loop moves each measurement and the reference on to when its torque acts; without that,
a delay of about a period makes the arm chatter and the error double.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from mobets.firmware_mock.lockstep import Delays, lockstep
from mobets.firmware_mock.robot import EmulatedRobot

MOBETS = Path(sys.executable).parent / "mobets"
PERIOD = 0.004


def test_delays_must_lie_within_a_period():
    Delays(0.001, 0.0039).check(PERIOD)
    for bad in (Delays(0.004, 0.0), Delays(0.0, 0.005), Delays(0.0, 0.0, -0.001)):
        with pytest.raises(ValueError, match="within one period"):
            bad.check(PERIOD)


def test_the_servos_report_the_state_read_s_before_the_tick(cfg, scenario):
    """With read_s = T/2, what the servos hold after a cycle is the state half a period in,
    which an undelayed robot shows after half a period; the plant itself ends at T."""
    period = 0.05  # long enough for the unpowered arm to sag by counts under gravity
    delayed = EmulatedRobot(cfg, scenario, lockstep(period, Delays(read_s=period / 2)))
    plain = EmulatedRobot(cfg, scenario, lockstep(period))
    present = lambda robot: [s.read(128, 8)[1] for s in robot.servos]  # noqa: E731 - velocity, position
    delayed.clock.step(period)
    plain.clock.step(period / 2)
    half = present(plain)
    assert present(delayed) == half
    plain.clock.step(period / 2)
    np.testing.assert_allclose(delayed.plant.y, plain.plant.y, rtol=0, atol=1e-12)
    assert present(plain) != half  # the arm moved meanwhile


def test_a_torque_acts_write_s_into_the_period(cfg, scenario):
    """The truth's applied torque over a delayed cycle: the previous one until write_s."""
    robot = EmulatedRobot(cfg, scenario, lockstep(PERIOD, Delays(write_s=PERIOD / 4)))
    before = robot.torque.copy()
    robot.clock.step(PERIOD)
    reference = EmulatedRobot(cfg, scenario, lockstep(PERIOD))
    reference.torque[:] = before
    reference.plant.advance(PERIOD / 4, before)
    reference.clock.step(3 * PERIOD / 4)
    np.testing.assert_allclose(robot.plant.y, reference.plant.y, rtol=0, atol=1e-12)




def _lockstep(tmp_path: Path, name: str, *args: str) -> dict:  # 4 s of the path at 250 Hz
    out = tmp_path / name
    r = subprocess.run([str(MOBETS), "run", "--emulate", "--lockstep", "--viewer", "none", "--rate", "250",
                        "--duration", "4", "--out", str(out), *args], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    return json.loads((out / "metrics.json").read_text())


def test_compensating_the_delays_brings_lockstep_back_to_its_undelayed_tracking(tmp_path):
    plain = _lockstep(tmp_path, "plain")["tracking"]
    delays = ("--latency-ms", "0.5,2.5")
    compensated_run = _lockstep(tmp_path, "compensated", *delays)
    compensated = compensated_run["tracking"]
    # what the loop measured: the same sample-to-torque intervals, as lock-step replays them
    assert compensated_run["loop"]["delays_ms"] == pytest.approx({"read": 0.0, "write": 3.0, "wheels": 0.0})
    raw = _lockstep(tmp_path, "raw", *delays, "--set", "loop.compensate_latency=false")["tracking"]
    assert compensated["converged"] and plain["converged"]
    after = "ee_rms_mm_after_convergence"
    assert compensated[after] <= 1.3 * plain[after]
    # delayed and not compensated: later, and about twice the error
    assert raw["convergence_time_s"] is None or raw["convergence_time_s"] > compensated["convergence_time_s"]
    assert (raw[after] if raw["converged"] else raw["ee_rms_mm"]) > 1.5 * compensated[after]


@pytest.mark.parametrize("args, says", [
    (["--latency-ms", "1,2"], "--latency-ms needs --lockstep"),
    (["--lockstep", "--rate", "250", "--latency-ms", "5,1"], "within one period"),
    (["--lockstep", "--latency-ms", "1"], "READ,WRITE[,WHEELS]"),
])
def test_bad_latency_is_one_line_and_exit_2(tmp_path, args, says):
    r = subprocess.run([str(MOBETS), "run", "--emulate", "--viewer", "none", "--duration", "0.1",
                        "--out", str(tmp_path / "bad"), *args], capture_output=True, text=True, timeout=120)
    assert r.returncode == 2, r.stderr
    assert says in r.stderr and "Traceback" not in r.stderr


def _realtime(tmp_path: Path, name: str) -> tuple[dict, str]:
    out = tmp_path / name
    r = subprocess.run([str(MOBETS), "run", "--emulate", "--viewer", "none", "--rate", "250", "--duration", "4",
                        "--out", str(out)], capture_output=True, text=True, timeout=300)
    assert r.returncode in (0, 5, 8), r.stderr  # 5, 8: the machine fell behind the wall clock, or its deadlines
    return json.loads((out / "metrics.json").read_text()), r.stdout


def _replayable(metrics: dict) -> str | None:
    """Why a real-time run is not one lock-step's constant delays can stand for, or None.

    Lock-step plays one READ, WRITE, WHEELS for every tick. A run that missed deadlines
    (a torque held over two periods), whose sample-to-torque interval spread over more than
    a quarter of a period (p99 against p50), or whose emulator lagged a quarter of a period
    behind the wall clock had timing no constant delay reproduces: under CI's load one
    such run tracked 0.265 mm against its replay's 0.175 with only 0.9 % of its ticks
    missed, and another 0.50 mm against 0.17 with 4 of 997 (0.4 %): a missed deadline at
    all is a freeze of a period or more, which is what lock-step cannot play."""
    loop, lag = metrics["loop"], (metrics.get("emulator") or {}).get("realtime_lag_ms") or {}
    arm, quarter_us = loop["sample_to_torque_us"]["arm"], 0.25 * PERIOD * 1e6
    if metrics["exit"] != "completed":
        return f"exit {metrics['exit']}"
    if loop["missed"] > 0:
        return f"{loop['missed']} of {loop['ticks']} deadlines missed"
    if arm["p99"] - arm["p50"] > quarter_us:
        return f"sample to torque p50 {arm['p50'] / 1e3:.2f} ms, p99 {arm['p99'] / 1e3:.2f} ms"
    if (lag.get("max") or 0.0) > quarter_us / 1e3:
        return f"emulator lag max {lag['max']:.2f} ms"
    return None


def test_lockstep_playing_the_delays_a_realtime_run_measured_tracks_as_that_run(tmp_path):
    """A real-time run measures its delays (loop.delays_ms); lock-step playing them gives
    its tracking, deterministically, within 30 %: CI's stand-in for a real-time run."""
    why_not = []
    for attempt in range(2):
        realtime, said = _realtime(tmp_path, f"realtime{attempt}")
        assert realtime["exit"] in ("completed", "emulator_lag", "overrun"), realtime["exit_reason"]
        why = _replayable(realtime)
        if why is None:
            break
        why_not.append(why)
    else:
        # A shared machine under load (CI beside other jobs) misses deadlines by the dozen;
        # such a run is not the real-time run this replays.
        pytest.skip(f"this machine did not keep steady real time in two runs: {'; '.join(why_not)}")
    d = realtime["loop"]["delays_ms"]
    assert 0.0 < d["write"] < 4.0  # a sample is taken after the deadline, its torque acts within the period
    if max(d["write"], d["wheels"]) < 4.0:  # delays lock-step can play: the run says how
        assert "to replay them: --lockstep --rate 250 --latency-ms" in said
    replay = _lockstep(tmp_path, "replay", "--latency-ms", f"{d['read']},{d['write']},{d['wheels']}")["tracking"]
    rt = realtime["tracking"]
    assert rt["converged"] and replay["converged"]
    # The tracking: the RMS after convergence. Not the whole run's, which the start sets (in
    # real time the unpowered arm sags while the host sets up, so it starts further off);
    # nor the max after the convergence time (the last time the error exceeds 1 mm), which
    # for either is often just under that threshold, whatever the tracking.
    after = "ee_rms_mm_after_convergence"
    assert abs(replay[after] - rt[after]) <= 0.3 * rt[after], (replay[after], rt[after], realtime["loop"], d)


def test_a_law_whose_model_misses_the_disturbances_is_still_predicted_without_bias(tmp_path):
    """NFTSM's nominal model omits the payload, the friction and the disturbances, so the
    acceleration it intends is off by them; predicted with it over the delays, its error
    doubled. Without the model's slow offset it tracks as it does undelayed."""
    plain = _lockstep(tmp_path, "plain", "--controller", "nftsm")["tracking"]
    delayed = _lockstep(tmp_path, "delayed", "--controller", "nftsm", "--latency-ms", "0.5,2.5")["tracking"]
    assert plain["converged"] and delayed["converged"]
    after = "ee_rms_mm_after_convergence"
    assert delayed[after] <= 1.3 * plain[after], (delayed[after], plain[after])


@pytest.mark.parametrize("rate_hz", [250.0, 25.0])
def test_the_prediction_drops_a_steady_model_offset_and_keeps_a_change(robot, rate_hz):
    """The intended acceleration steady at 3 rad/s^2 over a resting reference: the first
    period's prediction keeps most of it (at 250 Hz and over XBee's 25 Hz alike: the mean
    is slow against the period too), and after five of the mean's time constants it is gone."""
    from mobets.loop.control_loop import Latency

    dt, zero, offset = 1.0 / rate_hz, np.zeros(5), np.full(5, 3.0)
    latency = Latency(robot, max_lead_s=0.02)
    latency.torque_sent(zero, zero, offset, zero, dt)  # tau 0: the acceleration is f's
    assert np.all(latency.acceleration > 0.9 * offset)
    for _ in range(round(5 * max(Latency.BIAS_TIME_S / dt, Latency.BIAS_PERIODS))):
        latency.torque_sent(zero, zero, offset, zero, dt)
    assert np.all(np.abs(latency.acceleration) < 0.01 * offset)
