"""--servo: the emulated bus holds what a lab's might, and a bad spec is one clear line."""

from __future__ import annotations

import pytest
from hypothesis import given
from hypothesis import strategies as st

from mobets.core.config import ConfigError
from mobets.firmware_mock.dynamixel import Mx64
from mobets.firmware_mock.servo_variants import ServoSpecError, ServoVariant, parse_servo


def test_every_key_parses():
    assert parse_servo("id=3, model=29,firmware=38,voltage=9.5,baud=57600") == \
        ServoVariant(3, model=29, firmware=38, voltage_v=9.5, baud=57600)
    assert parse_servo("id=4") == ServoVariant(4)


@pytest.mark.parametrize(("spec", "says"), [
    ("model=29", "give the servo's id=N"), ("id=2,colour=red", "'colour=red' is not one of"),
    ("id=x", "whole numbers"), ("id=300", "id is 0..252"), ("id=1,voltage=99", "voltage is 0..25.5 V"),
    ("id=1,model=70000", "16-bit"), ("id=1,firmware=256", "firmware is 0..255"),
])
def test_a_bad_spec_says_what_is_wrong(spec, says):
    with pytest.raises(ServoSpecError, match=says):
        parse_servo(spec)


@given(st.text(max_size=40))
def test_any_text_is_a_variant_or_one_config_error(text):
    try:
        parse_servo(text)
    except ConfigError as e:
        assert "\n" not in str(e) and str(e).startswith("--servo ")


def test_a_servo_s_identity_survives_a_factory_reset():
    servo = Mx64(2, 1)
    servo.set_identity(model=29, firmware=38)
    assert servo.ping_params() == bytes([29, 0, 38])
    assert servo.factory_reset(0xFF) is None
    assert (servo.model_number, servo.value("Firmware Version"), servo.id) == (29, 38, 1)
