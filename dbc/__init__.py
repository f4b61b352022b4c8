"""The shipatt CAN protocol (DBC files), shipped as package data."""
from importlib import resources

PROTOCOL_V1 = "shipatt_v1.dbc"
NMEA2000 = "nmea2000_shipatt.dbc"     # the PGNs of the NMEA 2000 node (docs/nmea.md)


def path(name: str = PROTOCOL_V1) -> str:
    """Filesystem path of a DBC file shipped with the package."""
    return str(resources.files(__name__) / name)
