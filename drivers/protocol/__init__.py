"""Pure byte codecs of the robot's wire protocols: no I/O, no clock, no device state.

The host side (drivers/) and the device side (firmware_mock/) share them, as a client and
a server share a framer. Golden vectors from the vendor manuals guard against a bug that
both sides would otherwise agree on.
"""
