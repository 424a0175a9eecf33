"""posedot.view: live estimates into the viewers labs use (Foxglove over WebSocket or MCAP; Rerun), from posedot.client."""

from .foxglove_sink import FoxgloveSink
from .run import view

__all__ = ["FoxgloveSink", "view"]
