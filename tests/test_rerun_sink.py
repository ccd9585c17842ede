"""The Rerun live view and recording: what lands in run.rrd, read back with Rerun's own reader."""

from __future__ import annotations

import os
import subprocess
import sys
import threading
from collections import defaultdict

import numpy as np
import pytest
import rerun as rr  # noqa: E402 - after rerun_sink, which keeps analytics off first

from mobets.loop import rows as ring
from mobets.core.model.kinematics import Kinematics
from mobets.simulate import Simulation
from mobets.telemetry import layout, rerun_sink, viewer
from mobets.telemetry.rerun_sink import RerunTelemetry
from mobets.telemetry.robot_geometry import (
    decimated,
    ee_poses,
    robot_frames,
    robot_shapes,
    tick_numbers,
    yaw_quaternions,
)
from mobets.telemetry.viewer import (
    ViewerSpec,
    default_viewer,
    parse_viewer,
    quiet_analytics,
)

SIM_S = 0.5


@pytest.fixture(scope="module")
def sim_ts(cfg, scenario):
    """A short closed-loop run with the ESO, so that every plotted column but the loop's has data."""
    return Simulation(cfg, scenario, "eso-nftsm", SIM_S, cfg.loop.rate_hz).run().timeseries


def ring_rows(ts, t_offset: float = 0.0) -> np.ndarray:
    """What the control loop would have published for those ticks."""
    n = ts.rows
    rows = np.zeros((n, ring.WIDTH))
    s = ring.SLICES
    rows[:, s["t"]] = (ts.time + t_offset)[:, None]
    rows[:, s["mono"]] = np.arange(n)[:, None] * 0.002
    rows[:, s["lateness"]] = 1e-5 * (1 + np.arange(n) % 7)[:, None]
    rows[:, s["fresh"]] = (np.arange(n) % 5 != 0)[:, None]
    rows[:, s["skipped"]] = (np.arange(n) % 11 == 3)[:, None]
    rows[:, s["hold"]] = 1.0 + 0.3 * (np.arange(n) % 7 == 2)[:, None]  # a stall inside a tick now and then
    for name in ("theta_meas", "theta_d", "e1", "e2", "s", "tau", "x3_hat", "pose_d", "P_d"):
        rows[:, s[name]] = ts[name]
    rows[:, s["pose_odom"]] = ts["pose"]
    return rows


def read_rrd(path) -> dict[str, dict[str, np.ndarray]]:
    """entity -> {"tick": sorted ticks, column name: values}, for the temporal data of the recording."""
    reader = rr.chunk.RrdReader(path)
    recordings = reader.recordings()
    assert len(recordings) == 1 and recordings[0].application_id == "mobets"
    assert len(reader.blueprints()) == 1, "the blueprint travels with the recording"
    parts: dict[str, list] = defaultdict(list)
    for chunk in reader.stream():
        if chunk.is_static or chunk.is_empty:
            continue
        batch = chunk.to_record_batch()
        assert {"tick", "time"} <= set(chunk.timeline_names)
        parts[chunk.entity_path.lstrip("/")].append(batch)
    out = {}
    for entity, batches in parts.items():
        ticks = np.concatenate([b.column("tick").to_numpy() for b in batches])
        order = np.argsort(ticks, kind="stable")
        cols = {"tick": ticks[order]}
        for name in batches[0].schema.names:
            if ":" in name:  # Archetype:component
                values = [v for b in batches for v in b.column(name).to_pylist()]
                cols[name] = [values[i] for i in order]
        out[entity] = cols
    return out


def verify(path) -> None:
    env = {k: v for k, v in os.environ.items() if k != "FORCE_RERUN_ANALYTICS"} | {"CI": "1"}
    done = subprocess.run([sys.executable, "-m", "rerun", "rrd", "verify", str(path)], env=env,
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr


def scalars(data: dict, entity: str) -> np.ndarray:
    return np.array([v[0] for v in data[entity]["Scalars:scalars"]])


def test_a_simulated_timeseries_lands_in_the_rrd_with_every_series_and_the_robot(tmp_path, cfg, robot, sim_ts):
    ts, rate = sim_ts, cfg.loop.rate_hz
    sink = RerunTelemetry(tmp_path, ViewerSpec("none"), run_name="test-simulate", cfg=cfg, rate_hz=rate)
    sink.log_timeseries(ts)
    out = sink.close()
    assert out == {"rrd": str(tmp_path / "run.rrd"), "rows_sent": ts.rows, "dropped_chunks": 0, "dropped_rows": 0,
                   "viewer": "none"}
    assert sink.close() is out  # idempotent
    verify(tmp_path / "run.rrd")
    data = read_rrd(tmp_path / "run.rrd")

    cols = layout.all_columns(ts)
    known = {s.entity for s in layout.all_series() if np.isfinite(cols[s.column][:, s.index]).any()}
    assert {s.entity for s in layout.all_series()} - known == {"plots/loop/lateness_s", "plots/loop/fresh",
                                                                "plots/loop/skipped", "plots/loop/hold"}
    assert known <= set(data), sorted(known - set(data))
    assert not {e for e in data if e.startswith("plots/loop")}, "simulate has no loop: nothing is drawn for it"
    for e in ("plots/P_e/X", "plots/theta/3", "plots/ee_error/Z", "plots/x3_hat/R", "plots/f/1", "plots/tau/L"):
        assert np.array_equal(data[e]["tick"], np.arange(ts.rows)), e
    np.testing.assert_allclose(scalars(data, "plots/ee_error/Z"), 1e3 * (ts["P_d"][:, 2] - ts["P_e"][:, 2]))
    np.testing.assert_allclose(scalars(data, "plots/tau/L"), ts["tau"][:, 1])

    drawn = decimated(np.arange(ts.rows), rate)
    robot_entities = [f"robot/{s.link}" for s in robot_shapes(robot)] + ["robot/joints"]
    assert len(robot_entities) == 8
    for e in robot_entities:
        assert np.array_equal(data[e]["tick"], np.flatnonzero(drawn)), e
    for e in ("paths/ee/desired", "paths/ee/actual", "paths/platform/desired", "paths/platform/actual"):
        assert len(data[e]["tick"]) == ts.rows, e
    np.testing.assert_allclose(np.array(data["paths/ee/actual"]["Points3D:positions"])[:, 0], ts["P_e"][:, :3],
                               atol=1e-6)  # float32 in Rerun
    joints = np.array(data["robot/joints"]["Points3D:positions"])
    assert joints.shape == (drawn.sum(), 4, 3)
    np.testing.assert_allclose(joints[:, 3], ts["P_e"][drawn, :3], atol=1e-6)


def test_ring_rows_give_the_same_plots_with_P_e_from_forward_kinematics(tmp_path, cfg, robot, sim_ts):
    rate = cfg.loop.rate_hz
    rows = ring_rows(sim_ts, t_offset=-5 / rate)  # the first five ticks drive to the path's start: negative ticks
    sink = RerunTelemetry(tmp_path, ViewerSpec("none"), run_name="test-live", cfg=cfg, rate_hz=rate)
    accepted = [sink.submit_rows(rows[a:a + 10]) for a in range(0, len(rows), 10)]
    out = sink.close()
    assert all(accepted) and out["rows_sent"] == len(rows) and out["dropped_chunks"] == 0
    verify(tmp_path / "run.rrd")
    data = read_rrd(tmp_path / "run.rrd")

    ticks = tick_numbers(rows[:, 0], rate)
    assert ticks[0] == -5
    live_series = {s.entity for s in layout.all_series() if s.column != "f"}  # f is the emulator's to know
    assert live_series <= set(data), sorted(live_series - set(data))
    assert not {e for e in data if e.startswith(("plots/f/", "truth/"))}
    for e in ("plots/P_e/X", "plots/pose/phi", "plots/loop/fresh", "plots/joint_error/2"):
        assert np.array_equal(data[e]["tick"], ticks), e

    kin = Kinematics(robot)
    c = ring.columns(rows)
    fk = np.array([kin.ee_pose(c["pose_odom"][i], c["theta_meas"][i]) for i in range(len(rows))])
    for i, axis in enumerate(layout.EE_AXES):
        np.testing.assert_allclose(scalars(data, f"plots/P_e/{axis}"), fk[:, i], rtol=0, atol=1e-12)
    np.testing.assert_allclose(scalars(data, "plots/theta/2"), c["theta_meas"][:, 3])
    np.testing.assert_allclose(scalars(data, "plots/pose/x"), c["pose_odom"][:, 0])
    np.testing.assert_allclose(scalars(data, "plots/loop/lateness_s"), 1e6 * c["lateness"][:, 0])
    np.testing.assert_allclose(scalars(data, "plots/loop/fresh"), c["fresh"][:, 0])
    np.testing.assert_allclose(scalars(data, "plots/loop/skipped"), c["skipped"][:, 0])
    np.testing.assert_allclose(scalars(data, "plots/loop/hold"), c["hold"][:, 0])
    assert c["skipped"].sum() > 0
    np.testing.assert_allclose(scalars(data, "plots/joint_error/2"), 1e3 * (c["theta_d"][:, 3] - c["theta_meas"][:, 3]))
    assert np.array_equal(data["robot/base_link"]["tick"], ticks[decimated(ticks, rate)])


def test_truth_adds_only_what_the_live_stream_could_not_know(tmp_path, cfg, sim_ts):
    sink = RerunTelemetry(tmp_path, ViewerSpec("none"), run_name="test-truth", cfg=cfg, rate_hz=cfg.loop.rate_hz)
    sink.log_truth(sim_ts)
    sink.close()
    data = read_rrd(tmp_path / "run.rrd")
    truth = {f"truth/{s.entity}" for s in layout.all_series() if s.column in ("theta", "pose", "P_e")}
    assert set(data) == truth | {s.entity for s in layout.all_series() if s.column == "f"}
    np.testing.assert_allclose(scalars(data, "plots/f/3"), sim_ts["f"][:, 4])
    np.testing.assert_allclose(scalars(data, "truth/plots/P_e/Y"), sim_ts["P_e"][:, 1])


def test_a_stalled_worker_makes_submit_drop_and_count_never_wait(tmp_path, cfg, sim_ts, monkeypatch):
    sink = RerunTelemetry(tmp_path, ViewerSpec("none"), run_name="test-stall", cfg=cfg, rate_hz=cfg.loop.rate_hz,
                          queue_chunks=4)
    entered, release = threading.Event(), threading.Event()
    send = sink._send_live

    def stalled(rows):
        entered.set()
        release.wait()
        send(rows)

    monkeypatch.setattr(sink, "_send_live", stalled)
    chunk = ring_rows(sim_ts)[:10]
    assert sink.submit_rows(chunk)
    assert entered.wait(timeout=60), "the worker took the first chunk and is now stuck sending it"
    results: list[bool] = []
    producer = threading.Thread(target=lambda: results.extend(sink.submit_rows(chunk) for _ in range(50)))
    producer.start()
    producer.join(timeout=60)
    finished = not producer.is_alive()
    release.set()  # whatever happened, let the worker go before asserting
    assert finished, "submit_rows blocked on a stalled worker"
    assert results == [True] * 4 + [False] * 46
    assert (sink.dropped_chunks, sink.dropped_rows) == (46, 460)
    out = sink.close()
    assert (out["dropped_chunks"], out["dropped_rows"], out["rows_sent"]) == (46, 460, 50)
    assert "errors" not in out
    assert sink.submit_rows(chunk) is False  # after close: refused and counted, never raised


@pytest.mark.parametrize("text, spec", [
    ("spawn", ViewerSpec("spawn")),
    ("serve", ViewerSpec("serve")),
    ("none", ViewerSpec("none")),
    (" Connect ", ViewerSpec("connect")),
    ("connect=rerun+http://10.0.0.2:9876/proxy", ViewerSpec("connect", "rerun+http://10.0.0.2:9876/proxy")),
    ("connect rerun+https://viewer.example:443/proxy", ViewerSpec("connect", "rerun+https://viewer.example:443/proxy")),
    ("rerun+http://127.0.0.1:9877/proxy", ViewerSpec("connect", "rerun+http://127.0.0.1:9877/proxy")),
    ("rerun://host:9876/proxy", ViewerSpec("connect", "rerun://host:9876/proxy")),
])
def test_parse_viewer_accepts_every_documented_form(text, spec):
    assert parse_viewer(text) == spec


@pytest.mark.parametrize("text", ["spwan", "", "connect=", "connect=http://127.0.0.1:9876/proxy",
                                  "rerun+http://127.0.0.1:9876/", "file.rrd"])
def test_parse_viewer_names_the_bad_value_in_one_line(text):
    with pytest.raises(ValueError) as err:
        parse_viewer(text)
    msg = str(err.value)
    assert repr(text) in msg and "\n" not in msg
    assert "rerun+http://HOST:PORT/proxy" in msg


def test_default_viewer_spawns_only_for_a_desk_and_never_under_ci_or_pytest(monkeypatch):
    monkeypatch.setattr(viewer.sys, "platform", "linux")
    monkeypatch.setattr(viewer, "viewer_executable", lambda: "/opt/rerun")
    assert default_viewer({"DISPLAY": ":0"}) == ViewerSpec("spawn")
    assert default_viewer({"WAYLAND_DISPLAY": "wayland-0"}) == ViewerSpec("spawn")
    assert default_viewer({}) == ViewerSpec("none")
    assert default_viewer({"DISPLAY": ":0", "CI": "true"}) == ViewerSpec("none")
    assert default_viewer({"DISPLAY": ":0", "PYTEST_CURRENT_TEST": "x"}) == ViewerSpec("none")
    assert default_viewer() == ViewerSpec("none")  # this very process: pytest
    monkeypatch.setattr(viewer, "viewer_executable", lambda: None)
    assert default_viewer({"DISPLAY": ":0"}) == ViewerSpec("none")
    monkeypatch.setattr(viewer.sys, "platform", "darwin")
    monkeypatch.setattr(viewer, "viewer_executable", lambda: "/opt/rerun")
    assert default_viewer({}) == ViewerSpec("spawn")


def test_analytics_are_kept_off_for_us_and_our_children():
    assert "CI" in os.environ and "FORCE_RERUN_ANALYTICS" not in os.environ  # done when rerun_sink was imported
    env = {"CI": "true", "FORCE_RERUN_ANALYTICS": "1"}
    assert quiet_analytics(env) and env == {"CI": "true"}
    env = {"FORCE_RERUN_ANALYTICS": "1"}
    assert quiet_analytics(env) and env == {"CI": "1"}  # pytest is loaded in this process


def test_the_blueprint_is_the_layout_tables():
    bp = rerun_sink.build_blueprint()
    tabs = bp.root_container.contents
    names = [t.name for t in tabs]
    figures = [f.title for f in layout.FIGURES]
    assert names[0].startswith("robot")
    assert [n for n in names[1:] if n != layout.PATH_FIGURE[1]] == figures
    assert names.index(layout.PATH_FIGURE[1]) == names.index(figures[3]) + 1  # Fig. 8 after Fig. 7
    for fig, tab in zip(layout.FIGURES, [t for t in tabs[1:] if t.name != layout.PATH_FIGURE[1]]):
        assert [v.name for v in tab.contents] == [f"{p.title} [{p.unit}]" for p in fig.panels]
        for panel, view in zip(fig.panels, tab.contents):
            assert [e for e in view.contents if not e.startswith("truth/")] == [s.entity for s in panel.series]


def test_robot_geometry_matches_the_model(robot):
    rng = np.random.default_rng(3)
    n = 20
    pose = np.column_stack([rng.uniform(-2, 2, n), rng.uniform(-2, 2, n), rng.uniform(-np.pi, np.pi, n)])
    theta = rng.uniform(-1.2, 1.2, (n, 5))
    pose0, theta0 = pose.copy(), theta.copy()
    frames = robot_frames(robot, pose, theta)
    again = robot_frames(robot, pose, theta)
    assert np.array_equal(pose, pose0) and np.array_equal(theta, theta0), "inputs untouched"
    assert np.array_equal(frames.centres, again.centres) and np.array_equal(frames.ee, again.ee)

    kin = Kinematics(robot)
    fk = np.array([kin.ee_pose(pose[i], theta[i]) for i in range(n)])
    np.testing.assert_allclose(frames.ee, fk[:, :3], atol=1e-12)
    np.testing.assert_allclose(ee_poses(kin, pose, theta), fk, atol=1e-12)

    l, r = robot.half_track, robot.wheel_radius
    left_of_heading = np.column_stack([-np.sin(pose[:, 2]), np.cos(pose[:, 2])])
    np.testing.assert_allclose(frames.wheels[:, 0, :2], pose[:, :2] - l * left_of_heading, atol=1e-12)  # right
    np.testing.assert_allclose(frames.wheels[:, 1, :2], pose[:, :2] + l * left_of_heading, atol=1e-12)  # left
    np.testing.assert_allclose(frames.wheels[:, :, 2], r, atol=1e-12)

    shapes = robot_shapes(robot)
    body = [s.link for s in shapes].index("base_link")
    q, q_yaw = frames.quaternions[:, body], yaw_quaternions(pose[:, 2])
    np.testing.assert_allclose(np.abs(np.sum(q * q_yaw, axis=1)), 1.0, atol=1e-12)  # same rotation, up to sign
    np.testing.assert_allclose(frames.joints[:, 0], frames.centres[:, [s.link for s in shapes].index("arm_link_1")]
                               - np.array([0, 0, shapes[3].size[1] / 2]), atol=1e-12)  # link 1 stands on joint 1
    with pytest.raises(ValueError):
        robot_frames(robot, pose[:3], theta[:4])


def _free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_a_viewer_that_is_not_there_is_reported_and_the_rrd_is_still_complete(tmp_path, cfg, sim_ts):
    url = f"rerun+http://127.0.0.1:{_free_port()}/proxy"  # nobody listens there
    sink = RerunTelemetry(tmp_path, parse_viewer(url), run_name="test-no-viewer", cfg=cfg, rate_hz=cfg.loop.rate_hz)
    sink.log_timeseries(sim_ts)
    out = sink.close()
    assert out["viewer"] == "connect" and "refused" in out["viewer_error"].lower()
    assert out["rows_sent"] == sim_ts.rows
    verify(tmp_path / "run.rrd")
    assert len(read_rrd(tmp_path / "run.rrd")["plots/P_e/Z"]["tick"]) == sim_ts.rows


def test_a_viewer_that_goes_away_mid_run_does_not_make_close_raise(tmp_path, cfg, sim_ts):
    port = _free_port()
    server = rr.RecordingStream("viewer-stand-in")  # a gRPC proxy, as a viewer hosts one
    # renamed in rerun 0.47; found as rerun_sink.py finds it
    server_sink = getattr(rr, "RelayServerSink", None) or rr.GrpcServerSink
    server.set_sinks(server_sink(bind_ip="127.0.0.1", port=port))
    rows = ring_rows(sim_ts)
    sink = RerunTelemetry(tmp_path, parse_viewer(f"connect=rerun+http://127.0.0.1:{port}/proxy"),
                          run_name="test-lost-viewer", cfg=cfg, rate_hz=cfg.loop.rate_hz)
    for a in range(0, len(rows), 10):
        if a == 120:
            for _ in range(600):  # until the viewer has had some of the run (the worker batches every 0.1 s)
                if sink.rows_sent >= a:
                    break
                threading.Event().wait(0.05)
            server.disconnect()  # the viewer closes
        assert sink.submit_rows(rows[a:a + 10])
    out = sink.close()
    assert sink.rows_sent and out["viewer_url"].endswith(f":{port}/proxy")
    assert out["rows_sent"] == len(rows) and out["dropped_chunks"] == 0
    verify(tmp_path / "run.rrd")
    ticks = read_rrd(tmp_path / "run.rrd")["plots/tau/1"]["tick"]
    assert np.array_equal(ticks, tick_numbers(rows[:, 0], cfg.loop.rate_hz))


def test_rows_of_another_layout_are_refused_at_once(tmp_path, cfg):
    sink = RerunTelemetry(tmp_path, ViewerSpec("none"), run_name="test-width", cfg=cfg, rate_hz=cfg.loop.rate_hz)
    with pytest.raises(ValueError, match=str(ring.WIDTH)):
        sink.submit_rows(np.zeros((3, ring.WIDTH - 1)))
    assert sink.close()["rows_sent"] == 0
