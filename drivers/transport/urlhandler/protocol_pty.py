# URL format: pty://<pty path>[?latency_ms=N]
# A pseudo-terminal: the baud is accepted and ignored, bytes move at memory speed.
from mobets.drivers.transport.urlhandler import TransportSerial as Serial

__all__ = ["Serial"]
