"""posedot's zenoh microservice: a thin shell around posedot.StreamingEstimator."""

from .config import Settings, load_settings
from .service import Service

__all__ = ["Service", "Settings", "load_settings"]
