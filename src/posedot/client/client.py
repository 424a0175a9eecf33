"""`Client`: a running posedot service's estimates over zenoh, as typed records.

    with Client(connect="tcp/127.0.0.1:7447") as c:
        s = c.latest("drone1")                        # State
        h = c.history("drone1", start=s.seconds - 5)  # History (posedot.Estimates)

Every query asks with consolidation NONE, so that each instance's replies all come back; a
reply_err raises (QueryRefused and its subclasses), and an empty answer is explained: no
service (ServiceUnavailable) or no such body (UnknownBody), else it is truly empty.
"""

from __future__ import annotations

import json
import math
import numbers
import time
from datetime import datetime

import zenoh

from .errors import ServiceBusy, ServiceUnavailable, UnknownBody, refusal
from .records import History, Poses, State, decode, history
from .subscription import Stream, Subscription
from .zconfig import check_endpoints, zenoh_config

DEFAULT_CONNECT = "tcp/127.0.0.1:7447"


def time_bound(value) -> str:
    """A _time bound: a number is seconds in the stream's time base (t, or t_ns / 1e9); text (now(-10s), RFC3339) as given."""
    if value is None or value == "":
        return ""
    if isinstance(value, datetime):
        return repr(value.timestamp())
    if isinstance(value, numbers.Real) and not isinstance(value, bool):
        if not math.isfinite(value):
            raise ValueError(f"time bound {value!r} is not finite")
        return repr(float(value))
    if isinstance(value, str) and value.strip() and not any(c in value for c in ";[]"):
        return value.strip()
    raise ValueError(f"time bound {value!r}: expected seconds, a datetime, now(...) or RFC3339 text")


def selector(prefix: str, body: str, what: str, start=None, end=None, **params) -> str:
    """`<prefix>/<body>/<what>?_time=[start..end];k=v...`, leaving out what is None."""
    parts = []
    if start is not None or end is not None:
        parts.append(f"_time=[{time_bound(start)}..{time_bound(end)}]")
    parts += [f"{k}={v:g}" if isinstance(v, float) else f"{k}={v}" for k, v in params.items() if v is not None]
    return f"{prefix}/{body}/{what}" + ("?" + ";".join(parts) if parts else "")


def _check_body(body: str, wildcard: bool) -> None:
    kind = "a body name or a one-chunk wildcard (*, drone$*)" if wildcard else "one body's name (no wildcard, no /)"
    if not isinstance(body, str) or not body or "/" in body or (not wildcard and any(c in body for c in "*$?#")):
        raise ValueError(f"body {body!r}: expected {kind}")
    try:
        zenoh.KeyExpr(f"x/{body}/state")
    except zenoh.ZError as exc:
        raise ValueError(f"body {body!r}: expected {kind} ({exc})") from None


class Client:
    """A posedot consumer on a zenoh session: its own (connect= endpoints, or config= a zenoh JSON5 file) or session= yours.

    prefix is the service's `[output] prefix`; timeout bounds every query, in seconds.
    A session given is not closed by close(); one the client opened is.
    """

    def __init__(self, connect=None, config=None, session: zenoh.Session | None = None, *, prefix: str = "posedot",
                 timeout: float = 10.0, listen=None):
        if session is not None and (connect or config or listen):
            raise ValueError("give session=, or connect=/listen=/config= for a session of the client's own, not both")
        self.prefix, self.timeout = prefix, float(timeout)
        self._own = session is None
        if session is not None:
            self.session, self.where = session, "the given session"
            return
        listen = [listen] if isinstance(listen, str) else list(listen or [])
        connect = [connect] if isinstance(connect, str) else list(connect or ([] if config or listen else [DEFAULT_CONNECT]))
        check_endpoints([*connect, *listen])
        self.where = str(config) if config else ", ".join([*connect, *(f"listening on {e}" for e in listen)])
        try:
            self.session = zenoh.open(zenoh_config(file=config, connect=connect, listen=listen))
        except zenoh.ZError as exc:
            raise ServiceUnavailable(f"cannot open a zenoh session on {self.where}: {exc}") from None

    def close(self) -> None:
        if self._own:
            self.session.close()

    def __enter__(self) -> "Client":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # -- the service --------------------------------------------------------------------------------------------------
    def instances(self, timeout: float | None = None) -> list[str]:
        """The names of the instances whose liveliness token is up."""
        replies = self.session.liveliness().get(f"{self.prefix}/@alive/*", timeout=timeout or self.timeout)
        return sorted(str(r.ok.key_expr).rsplit("/", 1)[-1] for r in replies if r.ok is not None)

    def wait_for_service(self, timeout: float | None = None) -> list[str]:
        """Blocks until an instance is alive (then a little longer, for routes to settle); ServiceUnavailable past timeout."""
        wait = self.timeout if timeout is None else timeout
        deadline = time.monotonic() + wait
        while not (alive := self.instances(timeout=min(1.0, max(wait, 0.1)))):
            if time.monotonic() > deadline:
                raise ServiceUnavailable(f"no posedot service ({self.prefix}/@alive/*) answered on {self.where} within {wait:g} s: "
                                         "is `posedot serve` running there?")
            time.sleep(0.2)
        time.sleep(0.2)  # the token proves the route; declarations made next need a moment to reach the service
        return alive

    def status(self, since=None) -> list[dict]:
        """Every instance's @status reply (docs/protocol.md), sorted by instance."""
        sel = f"{self.prefix}/@status" + (f"?since={time_bound(since)}" if since is not None else "")
        oks, errs = self._get(sel, decode_json=True)
        if errs:
            raise refusal(sel, errs)
        return sorted(oks, key=lambda s: s.get("instance", ""))

    # -- estimates ----------------------------------------------------------------------------------------------------
    def latest(self, body: str, mode: str | None = None) -> State | None:
        """The newest state of body (of mode; default the service's first); None if the body has none yet."""
        _check_body(body, wildcard=False)
        sel = selector(self.prefix, body, "state", mode=mode)
        states = self._states(sel, body)
        return max(states, key=lambda s: s.seconds) if states else None

    def states(self, body: str, start=None, end=None, limit: int | None = None, mode: str | None = None) -> list[State]:
        """Every retained state of the bodies matching body (a name or a wildcard) with t in [start, end], in time order."""
        _check_body(body, wildcard=True)
        return self._states(selector(self.prefix, body, "state", *_range(start, end), mode=mode, limit=limit), body)

    def estimated_states(self, body: str, start=None, end=None, window: float | None = None, mode: str | None = None,
                         method: str | None = None) -> list[State]:
        """body's retained poses in [start, end] estimated again on the service: one State each, in time order."""
        _check_body(body, wildcard=False)
        sel = selector(self.prefix, body, "estimate", *_range(start, end), window=None if window is None else float(window), mode=mode,
                       method=method)
        return self._states(sel, body)

    def history(self, body: str, start=None, end=None, limit: int | None = None, mode: str | None = None) -> History:
        """One body's retained states with t in [start, end] (open ends: all of it), as posedot.Estimates with seq."""
        _check_body(body, wildcard=False)
        states = self.states(body, start, end, limit, mode)
        conf = self._estimator()
        return history(body, states, mode or conf["modes"][0], conf["method"], conf["window_samples"] or 0)

    def estimate(self, body: str, start=None, end=None, window: float | None = None, mode: str | None = None,
                 method: str | None = None) -> History:
        """body's retained poses in [start, end] estimated again on the service, with this window (s), mode and method.

        The service's own method and window unless asked otherwise; window= implies method="window".
        """
        states = self.estimated_states(body, start, end, window, mode, method)
        conf = self._estimator()
        used = method or ("window" if window is not None else conf["method"])
        samples = (conf["window_samples"] or 0) if window is None and used == "window" else 0
        return history(body, states, mode or conf["modes"][0], used, samples)

    def poses(self, body: str, start=None, end=None, limit: int | None = None) -> Poses:
        """body's raw poses as retained by the service, in [start, end]."""
        _check_body(body, wildcard=False)
        sel = selector(self.prefix, body, "pose", *_range(start, end), limit=limit)
        oks, errs = self._get(sel)
        if errs:
            raise refusal(sel, errs)
        if not oks:
            self._explain_empty(sel, body)
        return Poses.from_messages(body, sorted(_unique(oks), key=_seconds))

    # -- live ---------------------------------------------------------------------------------------------------------
    def subscribe(self, body: str, callback) -> Subscription:
        """Calls callback(State) on zenoh's thread for each state of the bodies matching body; close() the result to stop."""
        _check_body(body, wildcard=True)
        return Subscription(self.session, f"{self.prefix}/{body}/state", callback)

    def stream(self, body: str, maxsize: int = 100_000) -> Stream:
        """An iterator over the live states of body (a name or wildcard); past maxsize unread, new ones are dropped and counted."""
        _check_body(body, wildcard=True)
        return Stream(self.session, f"{self.prefix}/{body}/state", maxsize)

    # -- the plumbing -------------------------------------------------------------------------------------------------
    def _get(self, sel: str, decode_json: bool = False) -> tuple[list, list[str]]:
        oks, errs = [], []
        for r in self.session.get(sel, consolidation=zenoh.ConsolidationMode.NONE, timeout=self.timeout):
            if r.ok is None:
                errs.append(r.err.payload.to_string())
                continue
            raw = r.ok.payload.to_bytes()
            oks.append(json.loads(raw) if decode_json else decode(raw, str(r.ok.encoding)))
        return oks, errs

    def _states(self, sel: str, body: str) -> list[State]:
        oks, errs = self._get(sel)
        states = sorted((State.from_message(m) for m in _unique(oks)), key=lambda s: s.seconds)
        if errs:
            raise refusal(sel, errs, states)
        if not states:
            self._explain_empty(sel, body)
        return states

    def _explain_empty(self, sel: str, body: str) -> None:
        """Raises ServiceUnavailable or UnknownBody when that is why nothing came back; returns if the body is known."""
        for _ in range(5):
            replies = self.status()
            if not replies:
                raise ServiceUnavailable(f"{sel}: no posedot service answered on {self.where} within {self.timeout:g} s")
            if not any(r.get("busy") for r in replies):
                break
            time.sleep(0.05)
        else:
            raise ServiceBusy(sel, ["@status stayed busy, so the client cannot tell whether the body exists; try again"])
        known = sorted({b for r in replies for b in r.get("bodies", {})})
        pattern = zenoh.KeyExpr(f"{self.prefix}/{body}/state")
        if not any(pattern.intersects(zenoh.KeyExpr(f"{self.prefix}/{b}/state")) for b in known):
            raise UnknownBody(body, known)

    def _estimator(self) -> dict:
        replies = self.status()
        if not replies:
            raise ServiceUnavailable(f"no posedot service answered @status on {self.where} within {self.timeout:g} s")
        return replies[0]["config"]


def _range(start, end) -> tuple:
    """Both bounds, open ends as "": a query without _time would ask for the latest state only."""
    return ("" if start is None else start), ("" if end is None else end)


def _seconds(msg: dict) -> float:
    return msg["t_ns"] * 1e-9 if "t_ns" in msg else msg["t"]


def _unique(messages: list) -> list:
    """One message per (body, mode, time): instances that do not share bodies ([group] share = false) each answer."""
    seen, out = set(), []
    for m in messages:
        key = (m.get("body"), m.get("mode"), m.get("t_ns", m.get("t"))) if isinstance(m, dict) else id(m)
        if key not in seen:
            seen.add(key)
            out.append(m)
    return out
