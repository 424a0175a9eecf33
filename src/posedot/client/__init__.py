"""posedot.client: a running posedot service's estimates, typed (docs/client.md).

    from posedot.client import Client
    with Client(connect="tcp/127.0.0.1:7447") as c:
        print(c.latest("drone1").omega)
"""

from .aio import AsyncClient, AsyncStream
from .client import DEFAULT_CONNECT, Client
from .errors import ClientError, QueryRefused, QueryTooLarge, ServiceBusy, ServiceUnavailable, UnknownBody
from .records import History, Imu, Poses, State
from .subscription import Stream, Subscription

__all__ = ["AsyncClient", "AsyncStream", "Client", "ClientError", "DEFAULT_CONNECT", "History", "Imu", "Poses", "QueryRefused",
           "QueryTooLarge", "ServiceBusy", "ServiceUnavailable", "State", "Stream", "Subscription", "UnknownBody"]
