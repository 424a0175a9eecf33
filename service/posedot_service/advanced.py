"""zenoh.ext's advanced pub/sub, where a link may lose samples: the publisher keeps a cache and sends heartbeats, and
an advanced subscriber that sees a gap in a publisher's sequence asks that cache for what it missed."""

from __future__ import annotations

import zenoh
import zenoh.ext as ze

HEARTBEAT = 0.5  # s: how soon a subscriber notices that it missed a publisher's last samples
INPUT_CACHE = 10_000  # poses a bridge (simulate, replay) keeps per key for recovery


def publisher(session: zenoh.Session, key: str, advanced: bool, cache: int = INPUT_CACHE, heartbeat: float = HEARTBEAT, **options):
    """A plain publisher, or an AdvancedPublisher with a cache of `cache` samples and sample-miss heartbeats."""
    if not advanced:
        return session.declare_publisher(key, **options)
    return ze.declare_advanced_publisher(session, key, cache=ze.CacheConfig(max_samples=cache), publisher_detection=True,
                                         sample_miss_detection=ze.MissDetectionConfig(heartbeat=heartbeat), **options)


def subscriber(session: zenoh.Session, key_expr: str, handler, advanced: bool):
    """A plain subscriber, or an AdvancedSubscriber that recovers missed samples from advanced publishers' caches."""
    if not advanced:
        return session.declare_subscriber(key_expr, handler)
    return ze.declare_advanced_subscriber(session, key_expr, handler, history=ze.HistoryConfig(detect_late_publishers=True),
                                          recovery=ze.RecoveryConfig(heartbeat=True), subscriber_detection=True)
