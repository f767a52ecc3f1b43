"""Input devices: a real gamepad through pygame (SDL) when one is plugged in, else the
terminal keyboard. Both give a :class:`DeviceState` per ``read()``: the stick as
(right, up) after the dead zone, and the button events since the last read."""

from __future__ import annotations

import os
import sys
from dataclasses import dataclass, field

from racon_clients.sticks import DEAD_ZONE, KEY_DIRECTIONS, KeyStick, dead_zone


@dataclass
class DeviceState:
    right: float = 0.0
    up: float = 0.0
    events: list[str] = field(default_factory=list)  # push, next, prev, quit


class Gamepad:
    """The first joystick SDL sees (standard mapping: left stick, A push, LB/RB database,
    Start quit)."""

    kind = "gamepad"

    def __init__(self, index: int = 0, zone: float = DEAD_ZONE, joystick=None, pump=None) -> None:
        """The SDL joystick ``index``; or any object with pygame's joystick methods
        (``get_axis``, ``get_button``, ``get_numaxes``, ``get_numbuttons``, ``get_name``)."""
        if joystick is None:
            import pygame

            joystick = pygame.joystick.Joystick(index)
            joystick.init()
            pump = pygame.event.pump
            self._quit = pygame.joystick.quit
        else:
            self._quit = None
        self.joystick = joystick
        self._pump = pump or (lambda: None)
        self.name = joystick.get_name()
        self.zone = zone
        self._down: set[int] = set()

    def read(self) -> DeviceState:
        js = self.joystick
        self._pump()
        ax = js.get_axis(0) if js.get_numaxes() > 0 else 0.0
        ay = js.get_axis(1) if js.get_numaxes() > 1 else 0.0
        right, up = dead_zone(ax, -ay, self.zone)  # SDL's y axis points down
        events = []
        for button, event in ((0, "push"), (4, "prev"), (5, "next"), (7, "quit")):
            pressed = button < js.get_numbuttons() and js.get_button(button)
            if pressed and button not in self._down:
                events.append(event)
            (self._down.add if pressed else self._down.discard)(button)
        return DeviceState(right, up, events)

    def close(self) -> None:
        if self._quit is not None:
            self._quit()


class TerminalKeyboard:
    """Keys from the terminal in cbreak mode (no echo), read by the asyncio loop."""

    kind = "keyboard"
    name = "terminal keyboard"

    def __init__(self, loop, stick: KeyStick | None = None) -> None:
        import termios
        import tty

        self.stick = stick or KeyStick()
        try:
            self.fd = sys.stdin.fileno()
            tty_ok = os.isatty(self.fd)
        except (OSError, ValueError):  # stdin replaced (pytest, pipes of some runners)
            tty_ok = False
        if not tty_ok:
            raise OSError("the keyboard client needs a terminal (or use racon record --course)")
        self._termios = termios
        self._saved = termios.tcgetattr(self.fd)
        tty.setcbreak(self.fd)
        self._loop = loop
        loop.add_reader(self.fd, self._readable)

    def _readable(self) -> None:
        data = os.read(self.fd, 32).decode(errors="ignore")
        i = 0
        while i < len(data):
            if data[i] == "\x1b" and data[i : i + 3] in KEY_DIRECTIONS:
                self.stick.press(data[i : i + 3])
                i += 3
            else:
                self.stick.press(data[i].lower())
                i += 1

    def read(self) -> DeviceState:
        right, up = self.stick.stick()
        events, self.stick.events = self.stick.events, []
        return DeviceState(right, up, events)

    def close(self) -> None:
        self._loop.remove_reader(self.fd)
        self._termios.tcsetattr(self.fd, self._termios.TCSADRAIN, self._saved)


def gamepads() -> list[str]:
    """Names of the joysticks SDL sees ([] without pygame or without a device)."""
    try:
        os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")
        if not os.environ.get("DISPLAY"):
            os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
        import pygame
    except ImportError:
        return []
    pygame.display.init()  # SDL needs the video subsystem to pump joystick events
    pygame.joystick.init()
    return [pygame.joystick.Joystick(i).get_name() for i in range(pygame.joystick.get_count())]


def open_device(loop, prefer: str = "auto"):
    """A gamepad when one is present (or ``prefer='gamepad'``), else the terminal keyboard."""
    if prefer not in ("auto", "gamepad", "keyboard"):
        raise ValueError(f"unknown device {prefer!r}: auto, gamepad or keyboard")
    if prefer != "keyboard":
        if gamepads():
            return Gamepad()
        if prefer == "gamepad":
            raise OSError("no gamepad found (pygame/SDL sees no joystick)")
    return TerminalKeyboard(loop)
