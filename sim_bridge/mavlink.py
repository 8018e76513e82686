"""pymavlink in MAVLink 2 with the common dialect (set before any pymavlink import)."""
import os

os.environ["MAVLINK20"] = "1"

from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

__all__ = ["mavlink"]
