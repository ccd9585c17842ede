"""configs/wheel-boards.dbc against the wheel boards' codec (drivers/wheels/frames.py): any
frame one encodes, the other decodes to the same values, for every message and both boards,
so that python-can's can.viewer and can.logger, or any CAN tool, read the boards by name."""

from __future__ import annotations

from dataclasses import asdict
from pathlib import Path

import pytest
from hypothesis import given
from hypothesis import strategies as st

cantools = pytest.importorskip("cantools")

from mobets.drivers.wheels import frames as f  # noqa: E402

DBC = Path(__file__).resolve().parents[1] / "configs" / "wheel-boards.dbc"
BOARDS = {1: "RIGHT", 2: "LEFT"}


@pytest.fixture(scope="module")
def db():
    return cantools.database.load_file(str(DBC))


u8, u16, u32 = (st.integers(0, 2**n - 1) for n in (8, 16, 32))
node = st.sampled_from(sorted(BOARDS))
faults = st.integers(0, f.FAULT_BITS)


@st.composite
def status(draw):
    bits = draw(faults)
    return f.Status(draw(node), bits, draw(st.integers(0, f.FAULT_BITS)) & bits, draw(u16))


MESSAGES = st.one_of(
    st.builds(f.NmtCommand, st.sampled_from(list(f.Command)), st.integers(0, f.MAX_NODE)),
    st.builds(f.Sync, u8),
    status(),
    st.builds(f.EncoderState, node, u32, st.integers(*f.I24_RANGE), u8),
    st.builds(f.DriveState, node, st.integers(*f.I16_RANGE), st.integers(0, f.STATUS_FLAG_BITS), u8, u16),
    st.builds(f.Setpoint, node, st.integers(*f.I16_RANGE)),
    st.builds(f.Config, node, st.integers(1, 2**16 - 1), u16),
    st.builds(f.ConfigAck, node, st.integers(1, 2**16 - 1), u16),
    st.builds(f.Heartbeat, node, st.sampled_from(list(f.BoardState)), faults, u32, u8),
)


def _fields(msg) -> dict[str, int]:
    return {k: int(v) for k, v in asdict(msg).items() if k != "node" or isinstance(msg, f.NmtCommand)}


@given(MESSAGES)
def test_what_the_codec_encodes_the_dbc_decodes_to_the_same_values(db, msg):
    arbitration_id, data = f.encode(msg)
    assert db.decode_message(arbitration_id, data, decode_choices=False) == _fields(msg)


@given(MESSAGES)
def test_what_the_dbc_encodes_the_codec_decodes_to_the_same_message(db, msg):
    arbitration_id, _ = f.encode(msg)
    data = db.encode_message(arbitration_id, _fields(msg))
    assert f.decode(arbitration_id, data) == msg


def test_every_board_and_kind_has_its_message(db):
    names = {m.name for m in db.messages}
    kinds = ("STATUS", "ENCODER", "SETPOINT", "DRIVE", "CONFIG_ACK", "CONFIG", "HEARTBEAT")
    assert names == {"NMT", "SYNC"} | {f"{b}_{k}" for b in BOARDS.values() for k in kinds}
    for m in db.messages:  # each message's length is the codec's for its kind
        kind, _ = f.frame_kind(m.frame_id)
        assert m.length == kind.length, m.name
