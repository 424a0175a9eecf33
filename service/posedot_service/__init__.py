"""posedot's zenoh microservice: a thin shell around posedot.StreamingEstimator."""

__all__ = ["Service", "Settings", "load_settings"]


def __getattr__(name: str):
    # imported on first use: the history writer's process imports this package's disk modules alone
    if name == "Service":
        from .service import Service

        return Service
    if name in ("Settings", "load_settings"):
        from . import config

        return getattr(config, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
