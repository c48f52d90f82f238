"""The keyboard of manual flight (:mod:`mirrorbench.flight.manual`): the key map, terminal bytes
to key names, the key source a flight polls, and the rc of held keys (a terminal has no key-up).

Key names: 'up', 'down', 'left', 'right' (the arrows), 'space', 'esc', printable characters
lower-cased. Times are seconds on the drone's clock (:meth:`mirrorbench.flight.drone.Drone.now`).
"""

from __future__ import annotations

import os
import sys
import threading
from dataclasses import dataclass

from mirrorbench.errors import InputError

#: rc keys: key -> (channel index in (lr, fb, ud, yaw), sign).
RC_KEYS = {"left": (0, -1), "right": (0, 1), "up": (1, 1), "down": (1, -1),
           "w": (2, 1), "s": (2, -1), "a": (3, -1), "d": (3, 1)}
TAKEOFF_KEY, LAND_KEY, HANDOVER_KEY = "e", "q", "l"
MANUAL_KEYS = frozenset(RC_KEYS) | {TAKEOFF_KEY, LAND_KEY, HANDOVER_KEY}
KEYMAP_TEXT = ("arrows: left/right/forward/back, w/s: up/down, a/d: yaw left/right, e: take off, q: land, "
               "l: hand over to the autonomous landing (during it, any of these keys but l takes control back)")
#: Final bytes of the cursor keys' escape sequences (ESC [ A, or ESC O A in application mode).
_ARROWS = {ord("A"): "up", ord("B"): "down", ord("C"): "right", ord("D"): "left"}


@dataclass(frozen=True)
class ManualParams:
    """The manual keys' rc. ``rc_speed``: a held key's rc (the djitellopy keyboard script's
    ``speed = 50``); ``first_hold_s``: how long a single press holds (past a terminal's 0.25-0.6 s
    auto-repeat delay); ``repeat_hold_s``: how long each repeat holds (they come every 30-50 ms)."""

    rc_speed: int = 50
    first_hold_s: float = 0.6
    repeat_hold_s: float = 0.3


# --------------------------------------------------------------------------- keys
class KeyDecoder:
    """Terminal bytes -> key names: 'up'/'down'/'left'/'right' (``ESC [ A`` ... ``ESC O D``, also
    with modifiers, ``ESC [ 1 ; 2 A``), 'space', 'esc', printable characters lower-cased. A
    sequence split across reads is completed by the next :meth:`feed`."""

    def __init__(self):
        self._buf = b""

    def feed(self, data: bytes) -> list[str]:
        buf, out, i = self._buf + bytes(data), [], 0
        while i < len(buf):
            b = buf[i]
            if b == 0x1B:
                if i + 1 >= len(buf):
                    break  # maybe the start of a sequence: wait for the rest
                if buf[i + 1] not in b"[O":
                    out.append("esc")
                    i += 1
                    continue
                j = i + 2
                while j < len(buf) and buf[j] in b"0123456789;":
                    j += 1
                if j >= len(buf):
                    break
                if buf[j] in _ARROWS:
                    out.append(_ARROWS[buf[j]])
                i = j + 1
                continue
            if b == 0x20:
                out.append("space")
            elif 0x20 < b < 0x7F:
                out.append(chr(b).lower())
            i += 1
        self._buf = buf[i:]
        return out


class KeyQueue:
    """Key events ``(t, key)`` on the drone's clock. ``script``: ``[(dt, key), ...]`` with ``dt``
    seconds after the first :meth:`poll` (a scripted pilot); :meth:`push` adds one from any
    thread (the terminal reader, a test). :meth:`poll` returns the events due by ``now``, in order."""

    def __init__(self, script=()):
        self._script = sorted(((float(dt), str(k)) for dt, k in script), key=lambda e: e[0])
        self._events: list = []
        self._t0 = None
        self._lock = threading.Lock()

    def push(self, key: str, t: float) -> None:
        with self._lock:
            self._events.append((float(t), str(key)))

    def poll(self, now: float) -> list:
        with self._lock:
            if self._t0 is None:
                self._t0 = float(now)
                self._events += [(self._t0 + dt, k) for dt, k in self._script]
            self._events.sort(key=lambda e: e[0])
            due = [e for e in self._events if e[0] <= now]
            self._events = self._events[len(due):]
            return due


class HeldKeys:
    """The rc of the held keys (see the module docstring): per channel the last key's value
    until its hold runs out."""

    def __init__(self, params: ManualParams):
        self.P = params
        self._ch: list = [None] * 4  # (key, value, until)

    def press(self, key: str, t: float) -> None:
        ch, sign = RC_KEYS[key]
        cur = self._ch[ch]
        if cur is not None and cur[0] == key and t < cur[2]:  # a repeat while held
            self._ch[ch] = (key, cur[1], max(cur[2], t + self.P.repeat_hold_s))
        else:
            self._ch[ch] = (key, sign * int(self.P.rc_speed), t + self.P.first_hold_s)

    def clear(self) -> None:
        self._ch = [None] * 4

    def rc(self, t: float) -> tuple:
        out = []
        for i, c in enumerate(self._ch):
            if c is not None and t >= c[2]:
                self._ch[i] = c = None
            out.append(0 if c is None else c[1])
        return tuple(out)


def check_kill_key(kill_keys: bytes) -> frozenset:
    """The decoded names of ``--kill-key``'s bytes (:func:`~mirrorbench.flight.failsafe.kill_key_bytes`);
    refused when it is one of the manual keys."""
    names = frozenset("space" if b == 0x20 else chr(b).lower() for b in bytes(kill_keys or b""))
    clash = sorted(names & MANUAL_KEYS)
    if clash:
        raise InputError(f"--kill-key {clash[0]!r} is a key of --manual ({KEYMAP_TEXT}); choose another "
                         "(default space, or e.g. k)")
    return names


def require_terminal(stream=None) -> None:
    """--manual reads the keyboard: refuse when stdin is not a terminal."""
    try:
        tty = os.isatty((sys.stdin if stream is None else stream).fileno())
    except (AttributeError, OSError, ValueError):
        tty = False
    if not tty:
        raise InputError("--manual reads the keys from the terminal, and stdin is not a terminal (a pipe, a file "
                         "or none): run it in a terminal, not in the background or through a pipe")
