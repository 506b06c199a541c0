"""QoS profiles as rosbag2 writes them in `offered_qos_profiles` (a YAML list), and back."""
from __future__ import annotations

import yaml
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

_DURATIONS = ("deadline", "lifespan", "liveliness_lease_duration")


def _policy_name(value) -> str:
    return value.name.lower()


def profiles_to_yaml(profiles: list[QoSProfile]) -> str:
    entries = []
    for p in profiles:
        entry = {"history": _policy_name(p.history), "depth": int(p.depth),
                 "reliability": _policy_name(p.reliability), "durability": _policy_name(p.durability)}
        for name in _DURATIONS:
            sec, nsec = divmod(getattr(p, name).nanoseconds, 10**9)
            entry[name] = {"sec": int(sec), "nsec": int(nsec)}
        entry["liveliness"] = _policy_name(p.liveliness)
        entry["avoid_ros_namespace_conventions"] = bool(p.avoid_ros_namespace_conventions)
        entries.append(entry)
    return yaml.safe_dump(entries, sort_keys=False)


def _policy(kind, value):
    if isinstance(value, int):
        return kind(value)
    return kind[str(value).upper()]


def profile_from_yaml(text: str, depth: int = 1000) -> QoSProfile:
    """The profile to replay with: reliable if every recorded publisher was, transient local if any was (so that
    latched topics such as maps stay latched). A deep history, so that fast playback does not overwrite what a
    reader has not taken yet. Unreadable or empty text gives reliable, volatile."""
    try:
        entries = yaml.safe_load(text) or []
        reliable = all(_policy(ReliabilityPolicy, e["reliability"]) == ReliabilityPolicy.RELIABLE for e in entries)
        latched = any(_policy(DurabilityPolicy, e["durability"]) == DurabilityPolicy.TRANSIENT_LOCAL
                      for e in entries)
    except (yaml.YAMLError, KeyError, TypeError, ValueError):
        reliable, latched = True, False
    return QoSProfile(
        depth=1 if latched else depth,
        reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE)


def subscription_profile(offered: list[QoSProfile], depth: int = 1000) -> QoSProfile:
    """What a recorder subscribes with: reliable only when every publisher offers it (a reliable reader does not
    match a best-effort writer), transient local when every publisher is (to get latched messages)."""
    reliable = bool(offered) and all(p.reliability == ReliabilityPolicy.RELIABLE for p in offered)
    latched = bool(offered) and all(p.durability == DurabilityPolicy.TRANSIENT_LOCAL for p in offered)
    return QoSProfile(depth=depth, history=HistoryPolicy.KEEP_LAST,
                      reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE)

