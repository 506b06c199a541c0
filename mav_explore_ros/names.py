"""Topic names under a robot's namespace (plain strings: importing this needs no ROS)."""
from __future__ import annotations


def namespaced(namespace: str, name: str) -> str:
    """`name` under `namespace`: ('', 'map') -> 'map' (relative, resolved by the node), ('/uav1', 'map') ->
    '/uav1/map', ('/', 'map') -> '/map'."""
    if not namespace:
        return name
    return namespace.rstrip("/") + "/" + name


def absolute(namespace: str, name: str) -> str:
    """The absolute topic name as a recorder stores it: ('', 'step_result') -> '/step_result'."""
    full = namespaced(namespace or "/", name)
    return full if full.startswith("/") else "/" + full
