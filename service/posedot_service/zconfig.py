"""The service's zenoh configuration: posedot.client's, and the service's own transmit queue."""

from posedot.client.zconfig import PROTOCOLS, check_endpoints, zenoh_config  # noqa: F401

#: Batches of data a link's transmit queue holds (zenoh's default: 2, about 128 KB; 16, about
#: 1 MB, is zenoh's most: more trips an assertion in its pipeline), for the service's own
#: session: a burst of states rides out a busy moment instead of being dropped under
#: congestion_control "drop"; a persistently slow link still drops. A stall of the machine of
#: over ~50 ms at 36k states/s still drops some (one bench run in three lost 396 of 180k).
SERVICE_TX_BATCHES = 16
