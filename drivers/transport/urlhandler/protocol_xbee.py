# URL format: xbee://<device>?mode=transparent|api[&remote=<16 hex>][&escaped=1][...]
# See drivers/transport/xbee.py for the options.
from mobets.drivers.transport.urlhandler import TransportSerial as Serial

__all__ = ["Serial"]
