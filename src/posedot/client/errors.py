"""What a posedot client call can fail with: one base class, one subclass per cause a caller may act on."""

from __future__ import annotations


class ClientError(Exception):
    """Base of every error the client raises on purpose."""


class ServiceUnavailable(ClientError):
    """No posedot service answered (no liveliness token under `<prefix>/@alive/*`) within the timeout."""


class UnknownBody(ClientError, LookupError):
    """The services that answered know no body of this name (known: the names they listed in @status)."""

    def __init__(self, body: str, known: list[str]):
        self.body, self.known = body, sorted(known)
        shown = ", ".join(self.known[:20]) + (", ..." if len(self.known) > 20 else "")
        super().__init__(f"no posedot instance knows body {body!r} (known: {shown or 'none yet'})")


class QueryRefused(ClientError):
    """A service answered with a reply_err; texts holds every such reply, states what the others did answer."""

    def __init__(self, selector: str, texts: list[str], states: list | None = None):
        self.selector, self.texts, self.states = selector, list(texts), list(states or [])
        super().__init__(f"{selector}: " + "; ".join(self.texts))


class QueryTooLarge(QueryRefused):
    """Past one of the server's limits (query_cap, limit over the cap, max_reestimate_window or _span): narrow the query."""


class ServiceBusy(QueryRefused):
    """The service's query queue was full, or it was shutting down: try again."""


# The service's own reply_err phrases (service/posedot_service/queries.py): the test suite checks each against a live service.
_TOO_LARGE = ("over the server's cap", "over the server's max_reestimate")
_BUSY = ("too many queries in progress", "shutting down")


def refusal(selector: str, texts: list[str], states=None) -> QueryRefused:
    """The QueryRefused subclass that the service's error texts call for."""
    joined = " ".join(texts)
    if any(p in joined for p in _TOO_LARGE):
        return QueryTooLarge(selector, texts, states)
    if any(p in joined for p in _BUSY):
        return ServiceBusy(selector, texts, states)
    return QueryRefused(selector, texts, states)
