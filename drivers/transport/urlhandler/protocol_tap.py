# URL format: tap://<any transport url>[&file=PATH]
# Our spy:// wiretap under a name that does not shadow pyserial's own spy://.
from mobets.drivers.transport.urlhandler import TransportSerial as Serial

__all__ = ["Serial"]
