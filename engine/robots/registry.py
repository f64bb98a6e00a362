"""Robot hands by name: ``get("xhand")``, ``get("leap")``; ``register`` adds one.

The config key ``robot.name`` picks the hand (default ``xhand``). Only embodiments defined
in code are registered (no imports from user input).
"""

from __future__ import annotations

from .base import Embodiment, RobotError

_REGISTRY: dict[str, Embodiment] = {}


def register(embodiment: Embodiment, *, replace: bool = False) -> Embodiment:
    """Add ``embodiment`` under its name; a second one of that name needs ``replace``."""
    if embodiment.name in _REGISTRY and not replace:
        raise RobotError(f"robot {embodiment.name!r} is already registered")
    _REGISTRY[embodiment.name] = embodiment
    return embodiment


def get(name: str) -> Embodiment:
    """The registered embodiment ``name``; a clear error listing the known ones."""
    try:
        return _REGISTRY[name]
    except KeyError:
        raise RobotError(f"unknown robot {name!r} (known: {', '.join(names())})") from None


def names() -> list[str]:
    """The registered robot names, sorted."""
    return sorted(_REGISTRY)


def _register_builtin() -> None:
    from .leap import LEAP
    from .xhand import XHAND
    for e in (XHAND, LEAP):
        register(e, replace=True)


_register_builtin()
