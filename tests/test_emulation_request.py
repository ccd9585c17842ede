"""The emulator's options are defined once: an EmulationRequest that `mobets run --emulate`
builds, turned into the child's argv, parses back in `mobets emulate` into the same request."""

from __future__ import annotations

from pathlib import Path

import click
from hypothesis import given, settings
from hypothesis import strategies as st

from mobets.cli import cli
from mobets.cli.options import emulation_request
from mobets.emulation import EmulationRequest

FAULTS = ["silent:id=2,from=4", "drop:bus=dynamixel,p=0.1", "corrupt:bus=can,p=0.02", "stall:at=2,ms=50"]
OVERRIDES = ["controller.boundary_layer=0", "loop.rate_hz=200", "emulator.max_lag_ms=3.5"]

requests = st.builds(
    EmulationRequest,
    config_path=st.none() | st.sampled_from([Path("configs/mobets.toml"), Path("/tmp/a b/lab.toml")]),
    scenario_path=st.none() | st.just(Path("configs/scenarios/heavy.toml")),
    overrides=st.lists(st.sampled_from(OVERRIDES), max_size=3).map(tuple),
    protocol=st.sampled_from([None, 1, 2]),
    link=st.sampled_from(["serial", "xbee"]),
    faults=st.lists(st.sampled_from(FAULTS), max_size=3).map(tuple),
    servos=st.lists(st.sampled_from(["id=4", "id=2,model=29", "id=1,voltage=9.5", "id=3,baud=57600"]),
                    max_size=2).map(tuple),
    lockstep=st.booleans(),
    rate_hz=st.none() | st.floats(min_value=1.0, max_value=2000.0),
    wire_time=st.booleans(),
    latency_ms=st.none() | st.lists(st.floats(min_value=0.0, max_value=999.0), min_size=2, max_size=3).map(tuple),
)


def parsed_by_emulate(argv: list[str]) -> EmulationRequest:
    command = cli.commands["emulate"]
    with command.make_context("emulate", argv) as ctx:
        return emulation_request(ctx.params, ctx.params["rate"])


@settings(max_examples=200, deadline=None)
@given(requests)
def test_the_childs_argv_parses_back_into_the_same_request(request):
    assert parsed_by_emulate(request.argv()) == request


def test_the_defaults_ask_for_nothing_but_the_link():
    assert EmulationRequest().argv() == ["--link", "serial"]
    assert parsed_by_emulate([]) == EmulationRequest()


def test_real_time_asks_for_fifo_and_lockstep_does_not():
    assert EmulationRequest().options().fifo_priority is not None
    lockstep = EmulationRequest(lockstep=True, latency_ms=(0.5, 2.0)).options()
    assert lockstep.fifo_priority is None and lockstep.physics_fifo_priority is None
    assert (lockstep.delays.read_s, lockstep.delays.write_s, lockstep.delays.wheels_s) == (0.0005, 0.002, 0.0005)


def test_run_and_emulate_take_the_same_emulation_options():
    def names(command: click.Command) -> set[str]:
        return {p.name for p in command.params}
    shared = {"protocol", "link", "faults", "lockstep", "no_wire_time", "latency_ms", "config_path",
              "scenario_file", "overrides", "rate"}
    assert shared <= names(cli.commands["run"]) and shared <= names(cli.commands["emulate"])
