"""posedot: body-frame velocities and accelerations from motion-capture poses.

Conventions, once for the package: SI units; quaternions are Hamilton,
scalar first [w, x, y, z], rotating body -> world
(p_world = q ⊙ [0, p_body] ⊙ q̄); world z is up; timestamps are the pose's
capture time, float seconds or int64 nanoseconds, on any epoch.
"""

from importlib import metadata as _metadata

from .batch import Estimates, estimate
from .errors import InvalidPose
from .imu import ImuReading, VirtualImu
from .streaming import Rejection, StreamingEstimator, StreamUpdate

__all__ = ["Estimates", "ImuReading", "InvalidPose", "VirtualImu", "Rejection", "StreamingEstimator", "StreamUpdate", "estimate"]
try:  # the one version is pyproject's, read from the installed package's metadata
    __version__ = _metadata.version("posedot")
except _metadata.PackageNotFoundError:  # a source tree on sys.path, not installed
    __version__ = "0+unknown"
