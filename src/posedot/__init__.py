"""posedot: body-frame velocities and accelerations from motion-capture poses.

Conventions, once for the package: SI units; quaternions are Hamilton,
scalar first [w, x, y, z], rotating body -> world
(p_world = q ⊙ [0, p_body] ⊙ q̄); world z is up; timestamps are the pose's
capture time, float seconds or int64 nanoseconds, on any epoch.
"""

from importlib import metadata as _metadata

from .kernel_cache import key_kernel_cache as _key_kernel_cache

_key_kernel_cache()  # before any kernel is defined: numba's cache keyed on these sources

from .batch import Estimates, estimate  # noqa: E402
from .errors import InvalidPose  # noqa: E402
from .imu import ImuReading, VirtualImu  # noqa: E402
from .streaming import Rejection, StreamingEstimator, StreamUpdate  # noqa: E402

__all__ = ["Estimates", "ImuReading", "InvalidPose", "VirtualImu", "Rejection", "StreamingEstimator", "StreamUpdate", "estimate"]
try:  # the one version is pyproject's, read from the installed package's metadata
    __version__ = _metadata.version("posedot")
except _metadata.PackageNotFoundError:  # a source tree on sys.path, not installed
    __version__ = "0+unknown"
