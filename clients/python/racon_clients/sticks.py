"""Stick arithmetic, free of devices and I/O: dead zone, smoothing, keys to a stick.

A stick is ``(x, y)`` in the unit disc. The terminal clients have no camera: pushing the
stick up walks along world +X and right along world -Y (as ``racon drive``), so
:func:`screen_to_world` turns a device's (right, up) into the controller's world stick.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

DEAD_ZONE = 0.15
SMOOTHING_S = 0.12


def dead_zone(x: float, y: float, zone: float = DEAD_ZONE) -> tuple[float, float]:
    """Radial dead zone: (0, 0) inside ``zone``, then rescaled so the output starts at 0
    at the edge of the zone and reaches 1 at full throw; clamped to the unit disc."""
    if not (math.isfinite(x) and math.isfinite(y)):
        return 0.0, 0.0
    m = math.hypot(x, y)
    if m <= zone:
        return 0.0, 0.0
    scaled = min(1.0, (m - zone) / (1.0 - zone))
    return x / m * scaled, y / m * scaled


@dataclass
class Smoother:
    """First-order low-pass of a stick: time constant ``tau_s`` (0: no smoothing)."""

    tau_s: float = SMOOTHING_S
    value: tuple[float, float] = (0.0, 0.0)
    snap: float = 0.01  # below this length with a zero target, the output is exactly zero

    def update(self, target: tuple[float, float], dt_s: float) -> tuple[float, float]:
        if self.tau_s <= 0 or dt_s <= 0:
            self.value = target if self.tau_s <= 0 else self.value
            return self.value
        a = 1.0 - math.exp(-dt_s / self.tau_s)
        x = self.value[0] + (target[0] - self.value[0]) * a
        y = self.value[1] + (target[1] - self.value[1]) * a
        if target == (0.0, 0.0) and math.hypot(x, y) < self.snap:
            x, y = 0.0, 0.0
        self.value = (x, y)
        return self.value


def screen_to_world(right: float, up: float) -> tuple[float, float]:
    """A device's (right, up) to the controller's world stick (up: +X, right: -Y)."""
    return up, -right


KEY_DIRECTIONS = {  # (right, up) of each key
    "w": (0.0, 1.0),
    "s": (0.0, -1.0),
    "a": (-1.0, 0.0),
    "d": (1.0, 0.0),
    "\x1b[A": (0.0, 1.0),
    "\x1b[B": (0.0, -1.0),
    "\x1b[D": (-1.0, 0.0),
    "\x1b[C": (1.0, 0.0),
}


@dataclass
class KeyStick:
    """A stick from key presses (a terminal reports presses, not releases).

    A direction key sets the direction; pressing the same key again keeps it; +/- change
    the magnitude in steps of 0.1; space or x lets go of the stick.
    """

    magnitude: float = 0.45
    direction: tuple[float, float] = (0.0, 0.0)
    events: list[str] = field(default_factory=list)  # push, next, prev, quit (consumed by read)

    def press(self, key: str) -> None:
        if key in KEY_DIRECTIONS:
            self.direction = KEY_DIRECTIONS[key]
        elif key in ("+", "="):
            self.magnitude = min(1.0, round(self.magnitude + 0.1, 2))
        elif key == "-":
            self.magnitude = max(0.1, round(self.magnitude - 0.1, 2))
        elif key in (" ", "x"):
            self.direction = (0.0, 0.0)
        elif key == "p":
            self.events.append("push")
        elif key in ("]", "n"):
            self.events.append("next")
        elif key in ("[", "b"):
            self.events.append("prev")
        elif key in ("q", "\x03"):
            self.events.append("quit")

    def stick(self) -> tuple[float, float]:
        return self.direction[0] * self.magnitude, self.direction[1] * self.magnitude
