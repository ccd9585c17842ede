"""The live view must never cost a run: a viewer that freezes, a bad --out or --viewer,
a signal while the recording closes, and reports of damaged runs.

The commands are run as a user runs them (a process of their own, exit codes, files).
"""

from __future__ import annotations

import json
import socket
import subprocess
import sys
import threading
from pathlib import Path
from urllib.parse import urlparse

import pytest

from mobets.report import ReportError, run_report
from mobets.telemetry import rerun_sink
from mobets.telemetry.viewer import ViewerSpec, parse_viewer

MOBETS = Path(sys.executable).parent / "mobets"


def mobets(*args, cwd: Path, timeout: float = 180) -> subprocess.CompletedProcess:
    return subprocess.run([str(MOBETS), *map(str, args)], cwd=cwd, capture_output=True, text=True, timeout=timeout)


class FrozenViewer:
    """Takes TCP connections and never answers: a viewer that hung, or was stopped."""

    def __init__(self):
        self.sock = socket.socket()
        self.sock.bind(("127.0.0.1", 0))
        self.sock.listen(8)
        self.port = self.sock.getsockname()[1]
        self.peers: list[socket.socket] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._accept, daemon=True)
        self._thread.start()

    @property
    def url(self) -> str:
        return f"rerun+http://127.0.0.1:{self.port}/proxy"

    def _accept(self) -> None:
        self.sock.settimeout(0.2)
        while not self._stop.is_set():
            try:
                conn, _ = self.sock.accept()
                self.peers.append(conn)  # held open, never read
            except OSError:
                continue

    def close(self) -> None:
        self._stop.set()
        self._thread.join(5)
        for p in self.peers:
            p.close()
        self.sock.close()


@pytest.fixture
def frozen():
    viewer = FrozenViewer()
    yield viewer
    viewer.close()


@pytest.fixture(scope="module")
def short_run(tmp_path_factory) -> Path:
    work = tmp_path_factory.mktemp("live")
    r = mobets("simulate", "--duration", "0.2", "--viewer", "none", "--out", work / "run", cwd=work)
    assert r.returncode == 0, r.stderr
    return work / "run"


def test_a_frozen_viewer_costs_the_recording_its_viewer_not_the_run(tmp_path, cfg, frozen, monkeypatch, sim_ts):
    monkeypatch.setattr(rerun_sink, "CLOSE_TIMEOUT_S", 3.0)
    sink = rerun_sink.RerunTelemetry(tmp_path, ViewerSpec("connect", frozen.url), run_name="frozen", cfg=cfg,
                                     rate_hz=cfg.loop.rate_hz)
    sink.log_timeseries(sim_ts)
    done: dict = {}
    closer = threading.Thread(target=lambda: done.update(sink.close()))
    closer.start()
    closer.join(120)  # liveness, not timing: without the bound it waits for the viewer for ever
    assert not closer.is_alive(), "close() waited for a viewer that never answers"
    assert done["rows_sent"] == sim_ts.rows
    assert "did not take the data" in done.get("viewer_error", ""), done
    assert (tmp_path / "run.rrd").is_file()


@pytest.fixture(scope="module")
def sim_ts(cfg, scenario):
    from mobets.simulate import Simulation

    return Simulation(cfg, scenario, "nftsm", 0.2, cfg.loop.rate_hz).run().timeseries


def test_simulate_writes_its_run_before_the_viewer_can_lose_it(tmp_path, cfg, frozen):
    """A user who gives up on a hung viewer (Ctrl-C) still has the run's files."""
    out = tmp_path / "run"
    proc = subprocess.Popen([str(MOBETS), "simulate", "--duration", "0.2", "--viewer", f"connect={frozen.url}",
                             "--out", str(out)], cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        for _ in range(600):  # the files appear before the recording is closed
            if (out / "metrics.json").is_file() and (out / "timeseries.csv").is_file():
                break
            threading.Event().wait(0.1)
        assert (out / "metrics.json").is_file() and (out / "timeseries.csv").is_file()
        proc.send_signal(subprocess.signal.SIGINT)
        _, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode in (0, 130), err
    assert "Traceback" not in err, err
    m = json.loads((out / "metrics.json").read_text())  # whole, wherever the Ctrl-C landed
    assert m["exit"] == "completed" and m["tracking"]["ee_rms_mm"] > 0
    ticks = round(0.2 * cfg.loop.rate_hz) + 1  # 0 to 0.2 s, both ends
    assert len((out / "timeseries.csv").read_text().splitlines()) == 2 + ticks  # the units line, the header


def test_an_out_directory_that_cannot_be_made_is_bad_input_before_the_run(tmp_path):
    (tmp_path / "afile").write_text("")
    for cmd in (["simulate"], ["run", "--emulate", "--lockstep"]):
        r = mobets(*cmd, "--duration", "0.2", "--out", tmp_path / "afile" / "sub", cwd=tmp_path)
        assert r.returncode == 2, (cmd, r.returncode, r.stderr)
        lines = [line for line in r.stderr.splitlines() if line.strip()]
        assert len(lines) == 1 and "cannot create the output directory" in lines[0] and "--out" in lines[0], lines
        assert "Traceback" not in r.stderr


@pytest.mark.parametrize("text", ["connect=rerun+http://127.0.0.1:abc/proxy", "rerun+http://127.0.0.1:99999/proxy"])
def test_a_viewer_url_with_a_bad_port_is_refused(text):
    with pytest.raises(ValueError, match="port must be a number"):
        parse_viewer(text)


def test_spawn_without_a_display_is_one_warning_and_the_run_records(tmp_path, cfg, monkeypatch):
    for var in ("DISPLAY", "WAYLAND_DISPLAY"):
        monkeypatch.delenv(var, raising=False)
    monkeypatch.setattr("mobets.telemetry.viewer.sys.platform", "linux")
    sink = rerun_sink.RerunTelemetry(tmp_path, ViewerSpec("spawn"), run_name="headless", cfg=cfg,
                                     rate_hz=cfg.loop.rate_hz)
    out = sink.close()
    assert "no display" in out["viewer_error"] and "--viewer serve" in out["viewer_error"]
    assert (tmp_path / "run.rrd").is_file()


def test_serve_keeps_to_this_machine_unless_told_an_address():
    assert parse_viewer("serve") == ViewerSpec("serve", bind="127.0.0.1")
    assert not parse_viewer("serve").open_to_the_network
    wide = parse_viewer("serve=0.0.0.0")
    assert wide.bind == "0.0.0.0" and wide.open_to_the_network
    with pytest.raises(ValueError, match="serve= takes an IP address"):
        parse_viewer("serve=everyone")


def _outward_address() -> str | None:
    """This machine's address on a network interface, if it has one."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        try:
            s.connect(("10.255.255.255", 1))  # no packet is sent: this only picks the interface
            address = s.getsockname()[0]
        except OSError:
            return None
    return None if address.startswith("127.") else address


def _accepts(host: str, port: int) -> bool:
    try:
        with socket.create_connection((host, port), timeout=1.0):
            return True
    except OSError:
        return False


@pytest.mark.parametrize("bind", ["127.0.0.1", "0.0.0.0"])
def test_serve_listens_where_it_was_told(tmp_path, cfg, bind):
    outward = _outward_address()
    if outward is None:
        pytest.skip("no network interface besides loopback to try from")
    sink = rerun_sink.RerunTelemetry(tmp_path, ViewerSpec("serve", bind=bind), run_name="serve", cfg=cfg,
                                     rate_hz=cfg.loop.rate_hz)
    try:
        assert sink.viewer_error is None, sink.viewer_error
        port = urlparse(sink.viewer_url).port
        assert _accepts("127.0.0.1", port)
        assert _accepts(outward, port) == (bind == "0.0.0.0")
    finally:
        sink.close()


# -- reports of damaged runs ----------------------------------------------------------------------

def _copy(run: Path, dest: Path) -> Path:
    dest.mkdir()
    for name in ("metrics.json", "timeseries.csv"):
        (dest / name).write_bytes((run / name).read_bytes())
    return dest


def test_a_report_refuses_a_time_that_is_not_a_number(short_run, tmp_path):
    d = _copy(short_run, tmp_path / "bad")
    lines = (d / "timeseries.csv").read_text().splitlines()
    last = lines[-1].split(",")
    last[0] = "inf"
    (d / "timeseries.csv").write_text("\n".join(lines[:-1] + [",".join(last)]) + "\n")
    with pytest.raises(ReportError, match="time column"):
        run_report([d], tmp_path / "out")


def test_a_report_refuses_a_header_without_ticks(short_run, tmp_path):
    d = _copy(short_run, tmp_path / "header")
    units_and_header = (d / "timeseries.csv").read_text().splitlines()[:2]
    (d / "timeseries.csv").write_text("\n".join(units_and_header) + "\n")
    with pytest.raises(ReportError, match="no ticks"):
        run_report([d], tmp_path / "out")
    (d / "timeseries.csv").write_text("")
    with pytest.raises(ReportError, match="is empty"):
        run_report([d], tmp_path / "out")


def test_a_report_of_a_one_tick_run_draws_without_warnings(tmp_path):
    r = mobets("simulate", "--duration", "0.001", "--viewer", "none", "--out", tmp_path / "one", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    r = mobets("report", tmp_path / "one", "--out", tmp_path / "rep", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert "Warning" not in r.stderr, r.stderr
    assert (tmp_path / "rep" / "fig04_cartesian_tracking.png").is_file()


_EXIT_WITHOUT_CLOSE = """
import sys, time
from pathlib import Path
from mobets.core.config import load_config
from mobets.core.scenario import load_scenario, scenario_path
from mobets.simulate import Simulation
from mobets.telemetry import rerun_sink
from mobets.telemetry.viewer import ViewerSpec

cfg = load_config()
ts = Simulation(cfg, load_scenario(scenario_path(cfg)), "nftsm", 0.5, 500.0).run().timeseries
sink = rerun_sink.RerunTelemetry(Path(sys.argv[1]), ViewerSpec("connect", sys.argv[2]), run_name="exit",
                                 cfg=cfg, rate_hz=500.0)
sink.log_timeseries(ts)
for _ in range(300):  # until the worker has handed the rows to Rerun's stream
    if sink.rows_sent:
        break
    time.sleep(0.1)
print("sent", sink.rows_sent, flush=True)
sys.exit(130)  # a Ctrl-C before close(): the exit is all that is left
"""


def test_the_process_exits_though_a_frozen_viewer_holds_unsent_data(tmp_path, frozen):
    """Rerun's own exit hook flushes every stream without a bound. With a viewer that took
    the connection and froze, a process that left before close() (a Ctrl-C while the sink
    logged) never exited: seen in CI. The exit must be bounded whatever the way out."""
    proc = subprocess.run([sys.executable, "-c", _EXIT_WITHOUT_CLOSE, str(tmp_path), frozen.url], cwd=tmp_path,
                          capture_output=True, text=True, timeout=120)  # liveness: without the fix, for ever
    assert proc.returncode == 130, proc.stderr
    assert proc.stdout.startswith("sent ") and int(proc.stdout.split()[1]) > 0, proc.stdout
