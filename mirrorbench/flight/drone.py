"""The ``Drone`` interface the landing strategy flies, and the records it exchanges.

One protocol, several implementations, so the strategy is the same code in simulation and on a
real Tello: :class:`mirrorbench.flight.sim.SimTello` (in process, lock-step simulated time, the
rendered camera), and SDK clients (a real Tello or the UDP emulator) built on this module.

Records
-------
- :class:`Frame`: one decoded video frame, BGR (or gray) uint8, with a monotonically increasing
  ``index`` (a frozen stream keeps returning the same index), the time it was received on the
  ground station (``t_received_s``, the drone's clock :meth:`Drone.now`), the capture time when
  known (simulation only) and the :class:`~mirrorbench.optics.camera.CameraModel` of its size.
- :class:`TelloState`: the SDK state string's fields in the SDK's own units (integer degrees,
  cm, dm/s, 0.001 g, %; see the field docs), with ``received_at_s`` and ``age_s``.
- :class:`Reply`: the answer to one SDK command: ``ok``, the text, the latency, ``timed_out``.

Conventions: every time is seconds on the drone object's clock (:meth:`Drone.now`: simulated time
in simulation, ``time.monotonic()`` on a real link). ``rc`` values are the SDK's integers in
[-100, 100]: (left/right, forward/back, up/down, yaw), right / forward / up / clockwise positive.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np

#: Fields of the SDK 2.0/3.0 state string, in order (DJITelloPy #55), with their Python types.
STATE_FIELDS = {
    "mid": int, "x": int, "y": int, "z": int, "pitch": int, "roll": int, "yaw": int,
    "vgx": int, "vgy": int, "vgz": int, "templ": int, "temph": int, "tof": int, "h": int,
    "bat": int, "baro": float, "time": int, "agx": float, "agy": float, "agz": float,
}

#: rc channel limits (SDK: "rc a b c d", each -100..100).
RC_LIMIT = 100
#: SDK reply to a successful command.
OK = "ok"


@dataclass(frozen=True)
class Frame:
    """One video frame as the ground station sees it.

    ``image``: (H, W, 3) BGR or (H, W) gray uint8, row 0 at the top (the raw stream: mirror view
    above the split, forward view below). ``index``: frame counter of the stream (increments by
    at least 1 per new frame). ``t_received_s``: when it reached the ground station (drone clock).
    ``t_capture_s``: when the sensor exposed it (simulation; None on a real link). ``camera``: the
    CameraModel matching ``image``'s size.
    """

    image: np.ndarray
    index: int
    t_received_s: float
    camera: object
    t_capture_s: float | None = None


@dataclass(frozen=True)
class TelloState:
    """The Tello's state string (10 Hz), in SDK units.

    ``pitch``, ``roll``, ``yaw``: integer degrees (Tello Euler angles, see
    :mod:`mirrorbench.calib.imu`: pitch > 0 nose up, roll > 0 right side down, yaw > 0 clockwise).
    ``vgx``, ``vgy``, ``vgz``: ground speed in dm/s (nav frame: x forward at power-on, y right,
    z down; the frame on a real Tello is unverified). ``agx``, ``agy``, ``agz``: specific force in
    0.001 g, body frame (agz ~ -1000 at rest). ``h``: height above the take-off point, cm.
    ``tof``: time-of-flight distance to the floor, cm. ``bat``: battery %. ``baro``: barometric
    altitude, m. ``time``: motor-on time, s. ``templ``/``temph``: temperatures, deg C. ``mid``,
    ``x``, ``y``, ``z``: mission-pad fields (-1/-100 without pads).

    ``received_at_s``: when the ground station got it (drone clock); ``age_s``: how old it was
    when handed out by :meth:`Drone.state`. ``raw``: every key/value received (unknown ones too).
    """

    pitch: int = 0
    roll: int = 0
    yaw: int = 0
    vgx: int = 0
    vgy: int = 0
    vgz: int = 0
    templ: int = 60
    temph: int = 62
    tof: int = 10
    h: int = 0
    bat: int = 100
    baro: float = 100.0
    time: int = 0
    agx: float = 0.0
    agy: float = 0.0
    agz: float = -1000.0
    mid: int = -1
    x: int = -100
    y: int = -100
    z: int = -100
    received_at_s: float = 0.0
    age_s: float = 0.0
    raw: dict = field(default_factory=dict, compare=False)

    @classmethod
    def from_fields(cls, values: dict, received_at_s: float, age_s: float = 0.0) -> "TelloState":
        """Build from parsed ``key: value`` pairs (SDK names, e.g. from a state string); known
        keys are cast to their SDK type, unknown keys are kept in ``raw`` only."""
        kw = {}
        for k, typ in STATE_FIELDS.items():
            if k in values:
                v = values[k]
                try:
                    kw[k] = typ(v) if typ is float else int(round(float(v)))
                except (TypeError, ValueError):
                    continue
        return cls(**kw, received_at_s=float(received_at_s), age_s=float(age_s), raw=dict(values))

    def with_age(self, now_s: float) -> "TelloState":
        """A copy whose ``age_s`` is ``now_s - received_at_s``."""
        return dataclasses.replace(self, age_s=max(0.0, float(now_s) - self.received_at_s))


@dataclass(frozen=True)
class Reply:
    """The answer to one SDK command. ``ok`` is True only for the text ``ok`` (or a query's
    value, see ``is_value``); ``timed_out``: no reply within the timeout (``text`` is '');
    ``superseded``: another command went out before the reply came (also ``timed_out``)."""

    command: str
    text: str
    latency_s: float
    timed_out: bool = False
    is_value: bool = False
    superseded: bool = False

    @property
    def ok(self) -> bool:
        return not self.timed_out and (self.text.strip().lower() == OK or self.is_value)

    @property
    def error(self) -> bool:
        """A reply came and it is not ``ok`` (``error ...``, ``out of range``, ...)."""
        return not self.timed_out and not self.ok


class PendingReply:
    """A command in flight: :meth:`poll` returns its :class:`Reply` once answered, timed out or
    superseded (a later command was sent before its reply came: the reply can no longer be told
    apart, so it counts as lost), else None. ``wait_s``: how long :meth:`poll` may wait for it.

    ``PendingReply.answered(reply)`` wraps the reply of a drone whose commands block."""

    def __init__(self, command: str, poll=None, reply: Reply | None = None):
        self.command = command
        self._poll = poll
        self._reply = reply

    @classmethod
    def answered(cls, reply: Reply) -> "PendingReply":
        return cls(reply.command, reply=reply)

    @property
    def done(self) -> bool:
        return self._reply is not None

    def poll(self, wait_s: float = 0.0) -> Reply | None:
        if self._reply is None and self._poll is not None:
            self._reply = self._poll(wait_s)
        return self._reply


@runtime_checkable
class Drone(Protocol):
    """What the landing strategy needs from a drone (simulated or real).

    - :meth:`connect`: enter SDK mode (``command``) and start the state stream; returns the reply.
    - :meth:`now`: the drone clock in seconds (simulated time, or ``time.monotonic()``).
    - :meth:`next_frame`: the newest frame that arrived since the previous call, or None when
      none arrived within ``timeout_s`` (simulation: advances the clock by one control tick).
    - :meth:`state`: the latest :class:`TelloState` with its ``age_s``, or None before any.
    - :meth:`rc`: send ``rc lr fb ud yaw`` (clamped to +/-100; no reply).
    - :meth:`command`: send an SDK command and wait for its reply (``timeout_s`` None: the
      command's default, :func:`default_timeout_s`). Never re-sends.
    - :meth:`close`: release sockets / renderers (does NOT land; the strategy lands first).

    Optional: ``begin_command(text, timeout_s) -> PendingReply`` sends a command without waiting
    for its reply (a real link, :class:`~mirrorbench.flight.tello_client.TelloClient`); the
    strategy then polls the reply once per tick, so no reply ever holds the control loop. A drone
    without it (the lock-step simulation, whose commands take no wall time) is asked with
    :meth:`command`.
    """

    def connect(self) -> Reply: ...

    def now(self) -> float: ...

    def next_frame(self, timeout_s: float = 1.0) -> Frame | None: ...

    def state(self) -> TelloState | None: ...

    def rc(self, lr: int, fb: int, ud: int, yaw: int) -> None: ...

    def command(self, text: str, timeout_s: float | None = None) -> Reply: ...

    def close(self) -> None: ...


# ----------------------------------------------------------------------------- helpers
#: Default reply timeouts (s): djitellopy 2.5.0 waits 7 s for replies and 20 s for takeoff;
#: a move takes distance / speed plus settling, so it gets 5 s + 2 x distance / speed.
DEFAULT_REPLY_TIMEOUT_S = 7.0
TAKEOFF_TIMEOUT_S = 20.0
LAND_TIMEOUT_S = 20.0

_MOVES = ("forward", "back", "left", "right", "up", "down")


def default_timeout_s(text: str, speed_mps: float = 0.5) -> float:
    """Reply timeout for an SDK command (see the constants above for the sources)."""
    parts = text.strip().split()
    name = parts[0].lower() if parts else ""
    if name == "takeoff":
        return TAKEOFF_TIMEOUT_S
    if name == "land":
        return LAND_TIMEOUT_S
    try:
        if name in _MOVES and len(parts) == 2:
            return 5.0 + 2.0 * abs(float(parts[1])) / 100.0 / max(speed_mps, 0.1)
        if name == "go" and len(parts) >= 5:
            d = math.sqrt(sum(float(v) ** 2 for v in parts[1:4])) / 100.0
            return 5.0 + 2.0 * d / max(float(parts[4]) / 100.0, 0.1)
    except ValueError:
        pass
    return DEFAULT_REPLY_TIMEOUT_S


def clamp_rc(value) -> int:
    """One rc channel as the SDK takes it: an integer in [-100, 100] (NaN -> 0)."""
    v = float(value)
    if not math.isfinite(v):
        return 0
    return int(max(-RC_LIMIT, min(RC_LIMIT, round(v))))


def move_command(direction: str, cm: int) -> str:
    """``forward 40`` etc. (direction one of forward/back/left/right/up/down)."""
    if direction not in _MOVES:
        raise ValueError(f"move direction must be one of {_MOVES}, got {direction!r}")
    return f"{direction} {int(cm)}"


def go_command(x_cm: int, y_cm: int, z_cm: int, speed_cms: int) -> str:
    """``go x y z speed`` (SDK: x forward, y left, z up, cm; speed cm/s)."""
    return f"go {int(x_cm)} {int(y_cm)} {int(z_cm)} {int(speed_cms)}"
