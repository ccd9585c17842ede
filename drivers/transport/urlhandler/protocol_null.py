# URL format: null://<name>
# An in-process null modem (drivers.transport.null_modem) to a device-side endpoint.
from mobets.drivers.transport.urlhandler import TransportSerial as Serial

__all__ = ["Serial"]
