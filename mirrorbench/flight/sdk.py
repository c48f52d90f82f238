"""The Tello SDK on the wire: command grammar and ranges, reply texts, the state string, and the
H.264 Annex-B video stream cut into datagrams.

Units on the wire are the SDK's (cm, dm/s, degrees, 0.001 g, ``baro`` in m); they stay
inside this module and the ``state_*`` log columns. Everything else in the project is SI.

Sources (``../shared/notes/flight-facts.md``): Tello SDK 2.0 and 3.0 user guides (commands,
ranges, ports, the 10 Hz state string); DJITelloPy 2.5.0 ``tello.py`` (how a stock client
parses the state: ``INT_STATE_FIELDS`` / ``FLOAT_STATE_FIELDS``, reply handling, ``tof?`` as
``801mm``); tello_ros ``video_socket.cpp`` (the Tello sends SPS and PPS as their own datagrams
before each keyframe and the slice data in datagrams of at most 1460 bytes; a datagram shorter
than that ends a frame).

Reply texts that no guide fixes are marked **(assumption)** where they are defined; the first
session with a real Tello (``fly --tello --dry-run``) logs the real ones.
"""

from __future__ import annotations

import fractions
import re
from dataclasses import dataclass

import numpy as np

from mirrorbench.config.tello import TELLO_HEIGHT, TELLO_WIDTH
from mirrorbench.errors import InputError

# --------------------------------------------------------------------------- ports and sizes
TELLO_HOST = "192.168.10.1"
CMD_PORT = 8889
STATE_PORT = 8890
VIDEO_PORT = 11111
#: Largest video datagram the Tello sends (tello_ros video_socket.cpp).
VIDEO_DATAGRAM_MAX = 1460
#: State datagrams are sent at 10 Hz (SDK 2.0 guide).
STATE_RATE_HZ = 10.0
#: The drone lands by itself after this long without any command (SDK 3.0 guide, safety function).
AUTO_LAND_NO_COMMAND_S = 15.0
STREAM_WIDTH, STREAM_HEIGHT = TELLO_WIDTH, TELLO_HEIGHT

# --------------------------------------------------------------------------- replies
OK = "ok"
ERROR = "error"
#: (assumption) reply to a well-formed command whose argument is outside the SDK range; reported
#: by users of real Tellos for e.g. ``forward 10``; not ``ok`` either way.
OUT_OF_RANGE = "out of range"
#: Field-reported error texts (flight-facts: DJITelloPy issues #15, #57, #201).
ERROR_NO_VALID_IMU = "error No valid imu"
ERROR_MOTOR_STOP = "error Motor stop"
ERROR_NOT_JOYSTICK = "error Not joystick"


def unknown_command_reply(text: str) -> str:
    """(assumption) the reply to a command the SDK does not know."""
    return f"unknown command: {text}"


def reply_is_ok(text: str) -> bool:
    """True for the SDK's success reply (exactly ``ok``, case and whitespace ignored).

    djitellopy tests ``'ok' in reply.lower()``, which would also accept ``unknown command: look``;
    we do not."""
    return text.strip().lower() == OK


# --------------------------------------------------------------------------- command grammar
class CommandError(InputError):
    """A command the SDK rejects before acting on it; ``reply`` is the text the drone answers
    (``None`` where the drone ignores it silently, as it does a malformed ``rc``)."""

    def __init__(self, text: str, reply: str | None, why: str):
        self.text, self.reply, self.why = text, reply, why
        super().__init__(f"Tello command {text!r}: {why}")


@dataclass(frozen=True)
class Command:
    """One parsed SDK command. ``args`` holds ints (ranges checked) or strings."""

    name: str
    args: tuple
    text: str

    @property
    def spec(self) -> "CommandSpec":
        return COMMANDS[self.name]

    @property
    def replies(self) -> bool:
        return self.spec.replies

    @property
    def retry_safe(self) -> bool:
        return self.spec.retry_safe

    @property
    def is_motion(self) -> bool:
        return self.spec.kind == "motion"


@dataclass(frozen=True)
class CommandSpec:
    """Grammar of one command: argument kinds (``(lo, hi)`` int ranges or a tuple of allowed
    words or ``str``), whether the drone replies, whether resending it after a lost reply is
    harmless (``retry_safe``), and its kind (control, motion, set, read, rc)."""

    name: str
    args: tuple = ()
    kind: str = "set"
    replies: bool = True
    retry_safe: bool = True


MOVE_CM = (20, 500)
ROTATE_DEG = (1, 360)
GO_CM = (-500, 500)
GO_SPEED = (10, 100)
CURVE_SPEED = (10, 60)
RC = (-100, 100)
SPEED_CMPS = (10, 100)
PORT = (1025, 65535)
#: ``go``/``curve`` refuse a target whose x, y and z all lie within this (SDK 2.0 guide).
GO_MIN_CM = 20

_SPECS = [
    CommandSpec("command", kind="control"),
    CommandSpec("takeoff", kind="motion", retry_safe=False),
    CommandSpec("land", kind="motion", retry_safe=False),
    CommandSpec("throwfly", kind="motion", retry_safe=False),
    CommandSpec("streamon"), CommandSpec("streamoff"),
    CommandSpec("emergency", kind="control", replies=False, retry_safe=False),
    CommandSpec("reboot", kind="control", replies=False, retry_safe=False),
    CommandSpec("stop", kind="control"),
    CommandSpec("keepalive", kind="control"),
    CommandSpec("motoron"), CommandSpec("motoroff"),
    *[CommandSpec(d, (MOVE_CM,), kind="motion", retry_safe=False)
      for d in ("up", "down", "left", "right", "forward", "back")],
    CommandSpec("cw", (ROTATE_DEG,), kind="motion", retry_safe=False),
    CommandSpec("ccw", (ROTATE_DEG,), kind="motion", retry_safe=False),
    CommandSpec("flip", (("l", "r", "f", "b"),), kind="motion", retry_safe=False),
    CommandSpec("go", (GO_CM, GO_CM, GO_CM, GO_SPEED), kind="motion", retry_safe=False),
    CommandSpec("curve", (GO_CM,) * 6 + (CURVE_SPEED,), kind="motion", retry_safe=False),
    CommandSpec("rc", (RC,) * 4, kind="rc", replies=False, retry_safe=False),
    CommandSpec("speed", (SPEED_CMPS,)),
    CommandSpec("port", (PORT, PORT)),
    CommandSpec("setfps", (("low", "middle", "high"),)),
    CommandSpec("setbitrate", ((0, 5),)),
    CommandSpec("setresolution", (("low", "high"),)),
    CommandSpec("downvision", ((0, 1),)),
    CommandSpec("mon"), CommandSpec("moff"),
    CommandSpec("mdirection", ((0, 2),)),
    CommandSpec("wifi", (str, str)), CommandSpec("ap", (str, str)),
    *[CommandSpec(q, kind="read") for q in ("speed?", "battery?", "time?", "wifi?", "sdk?", "sn?",
                                             "height?", "temp?", "attitude?", "baro?",
                                             "acceleration?", "tof?", "active?", "hardware?")],
]
COMMANDS: dict[str, CommandSpec] = {s.name: s for s in _SPECS}
MOVE_DIRECTIONS = ("up", "down", "left", "right", "forward", "back")

_INT = re.compile(r"^[+-]?\d+$")


def parse_command(text: str | bytes) -> Command:
    """Parse and range-check one SDK command text (as the drone would receive it).

    Raises :class:`CommandError` carrying the drone's reply: ``unknown command: ...`` for an
    unknown word, ``error`` for a wrong argument count or a non-integer, ``out of range`` for
    an integer outside the SDK's range or a ``go`` whose x, y and z all lie within +-20 cm.
    A malformed ``rc`` gets no reply (``reply=None``), as the drone ignores it.
    """
    if isinstance(text, bytes):
        try:
            text = text.decode("utf-8")
        except UnicodeDecodeError:
            raise CommandError(repr(text), ERROR, "not UTF-8") from None
    raw = text.strip()
    words = raw.split()
    if not words:
        raise CommandError(raw, ERROR, "empty command")
    name = words[0].lower()
    spec = COMMANDS.get(name)
    if spec is None:
        raise CommandError(raw, unknown_command_reply(raw), "unknown command")
    silent = None if not spec.replies else ERROR
    given = words[1:]
    if len(given) != len(spec.args):
        raise CommandError(raw, silent, f"takes {len(spec.args)} argument(s), got {len(given)}")
    args = []
    for w, kind in zip(given, spec.args):
        if kind is str:
            args.append(w)
        elif isinstance(kind, tuple) and kind and isinstance(kind[0], str):
            if w.lower() not in kind:
                raise CommandError(raw, silent if silent is None else OUT_OF_RANGE,
                                   f"{w!r} is not one of {', '.join(kind)}")
            args.append(w.lower())
        else:
            if not _INT.match(w):
                raise CommandError(raw, silent, f"{w!r} is not an integer")
            v = int(w)
            lo, hi = kind
            if not lo <= v <= hi:
                raise CommandError(raw, silent if silent is None else OUT_OF_RANGE,
                                   f"{v} is outside [{lo}, {hi}]")
            args.append(v)
    if name in ("go", "curve"):
        pts = [args[0:3]] if name == "go" else [args[0:3], args[3:6]]
        for p in pts:
            if all(-GO_MIN_CM <= c <= GO_MIN_CM for c in p):
                raise CommandError(raw, OUT_OF_RANGE,
                                   f"x, y and z all within +-{GO_MIN_CM} cm ({p[0]} {p[1]} {p[2]})")
    return Command(name, tuple(args), raw)


def format_command(name: str, *args) -> str:
    """The wire text of a command (``format_command('go', 30, 0, -25, 30)`` -> ``'go 30 0 -25 30'``),
    checked by :func:`parse_command` so an out-of-range value never leaves the program."""
    text = " ".join([name, *(str(int(a)) if not isinstance(a, str) else a for a in args)])
    parse_command(text)
    return text


# --------------------------------------------------------------------------- read replies
def format_read_reply(name: str, state: dict, extra: dict | None = None) -> str:
    """Reply text of a read command (``battery?`` ...) from state fields in SDK units.

    Formats as reported from real drones (assumption where no guide gives one): ``battery?`` ->
    ``87``; ``height?`` -> ``10dm``; ``tof?`` -> ``801mm`` (djitellopy parses ``int(r[:-2])``);
    ``temp?`` -> ``83~86C``; ``time?`` -> ``12s``; ``speed?`` -> ``100.0``; ``attitude?`` ->
    ``pitch:0;roll:0;yaw:0;``; ``acceleration?`` -> ``agx:..;agy:..;agz:..;``; ``baro?`` ->
    the float; ``wifi?`` -> SNR; ``sdk?`` -> ``30``; ``sn?`` the serial number.
    """
    extra = extra or {}
    s = state
    if name == "battery?":
        return str(int(s["bat"]))
    if name == "height?":
        return f"{int(round(s['h'] / 10.0))}dm"
    if name == "tof?":
        return f"{int(s['tof']) * 10}mm"
    if name == "temp?":
        return f"{int(s['templ'])}~{int(s['temph'])}C"
    if name == "time?":
        return f"{int(s['time'])}s"
    if name == "speed?":
        return f"{float(extra.get('speed_cmps', 100.0)):.1f}"
    if name == "attitude?":
        return f"pitch:{int(s['pitch'])};roll:{int(s['roll'])};yaw:{int(s['yaw'])};"
    if name == "acceleration?":
        return f"agx:{float(s['agx']):.2f};agy:{float(s['agy']):.2f};agz:{float(s['agz']):.2f};"
    if name == "baro?":
        return f"{float(s['baro']):.6f}"
    if name == "wifi?":
        return str(int(extra.get("wifi_snr", 90)))
    if name == "sdk?":
        return str(extra.get("sdk", "30"))
    if name == "sn?":
        return str(extra.get("sn", "MBSIM0000000001"))
    if name == "active?":
        return "ok"
    if name == "hardware?":
        return "RMTT"
    raise InputError(f"not a read command: {name!r}")


# --------------------------------------------------------------------------- state string
#: Field order and printf formats of the SDK 2.0 EDU / 3.0 state string (DJITelloPy #55).
STATE_FIELDS = (
    ("mid", "%d"), ("x", "%d"), ("y", "%d"), ("z", "%d"), ("mpry", "%s"),
    ("pitch", "%d"), ("roll", "%d"), ("yaw", "%d"),
    ("vgx", "%d"), ("vgy", "%d"), ("vgz", "%d"),
    ("templ", "%d"), ("temph", "%d"), ("tof", "%d"), ("h", "%d"), ("bat", "%d"),
    ("baro", "%.2f"), ("time", "%d"), ("agx", "%.2f"), ("agy", "%.2f"), ("agz", "%.2f"),
)
#: As djitellopy 2.5.0 ``Tello.INT_STATE_FIELDS`` / ``FLOAT_STATE_FIELDS`` type them.
INT_STATE_FIELDS = ("mid", "x", "y", "z", "pitch", "roll", "yaw", "vgx", "vgy", "vgz",
                    "templ", "temph", "tof", "h", "bat", "time")
FLOAT_STATE_FIELDS = ("baro", "agx", "agy", "agz")
#: Mission pads off: (assumption, as logged from SDK 2.0 EDU firmware) mid -2, x/y/z -200.
PADS_OFF = {"mid": -2, "x": -200, "y": -200, "z": -200, "mpry": "0,0,0"}


def format_state(fields: dict) -> str:
    """The state datagram text: ``mid:-2;x:-200;...;agz:-1000.00;\\r\\n`` (ASCII).

    ``fields`` holds SDK units (pitch/roll/yaw deg, vg* dm/s, temperatures C, tof/h cm, bat %,
    baro m, time s, ag* 0.001 g); missing mission-pad fields take :data:`PADS_OFF`. Integer
    fields are rounded half away from zero, as a C ``(int)roundf`` would."""
    vals = {**PADS_OFF, **fields}
    parts = []
    for key, fmt in STATE_FIELDS:
        if key not in vals:
            raise InputError(f"format_state: missing field {key!r}")
        v = vals[key]
        if fmt == "%d":
            v = int(np.sign(v) * np.floor(abs(float(v)) + 0.5))
        elif fmt == "%.2f":
            v = float(v)
        parts.append(f"{key}:{fmt % v}")
    return ";".join(parts) + ";\r\n"


def parse_state(text: str | bytes) -> dict:
    """Parse one state datagram exactly as djitellopy 2.5.0 does: ``key:value`` pairs split on
    ``;``; the int fields to int, the float fields to float, every other value kept as text
    (``mpry`` stays ``'0,0,0'``); a value that does not convert is dropped; ``ok`` gives {}."""
    if isinstance(text, bytes):
        text = text.decode("ascii", errors="replace")
    text = text.strip()
    if text == "ok":
        return {}
    out: dict = {}
    for field in text.split(";"):
        split = field.split(":")
        if len(split) < 2:
            continue
        key, value = split[0], split[1]
        if key in INT_STATE_FIELDS:
            try:
                value = int(value)
            except ValueError:
                continue
        elif key in FLOAT_STATE_FIELDS:
            try:
                value = float(value)
            except ValueError:
                continue
        out[key] = value
    return out


# --------------------------------------------------------------------------- H.264 Annex-B
NAL_SLICE, NAL_IDR, NAL_SEI, NAL_SPS, NAL_PPS, NAL_AUD = 1, 5, 6, 7, 8, 9
_START = re.compile(b"\x00\x00\x01")


def split_annexb(stream: bytes) -> list[bytes]:
    """Split an Annex-B byte stream into NAL units, each kept with its start code
    (``00 00 00 01`` or ``00 00 01``), so ``b''.join(split_annexb(s)) == s`` for a stream that
    begins with a start code."""
    starts = []
    for m in _START.finditer(stream):
        i = m.start()
        if i > 0 and stream[i - 1] == 0:
            i -= 1  # four-byte start code
        if not starts or i > starts[-1]:
            starts.append(i)
    if not starts:
        return []
    if starts[0] != 0:
        raise InputError("Annex-B stream does not begin with a start code")
    return [stream[a:b] for a, b in zip(starts, starts[1:] + [len(stream)])]


def nal_type(nal: bytes) -> int:
    """``nal_unit_type`` (5 bits) of a NAL unit given with its start code."""
    off = 4 if nal[:4] == b"\x00\x00\x00\x01" else 3
    return nal[off] & 0x1F


def packetize(nals: list[bytes], max_size: int = VIDEO_DATAGRAM_MAX) -> list[bytes]:
    """Cut one encoded frame's NAL units into datagrams the way the Tello sends them: SPS and PPS
    each in a datagram of their own, the rest of the frame concatenated and cut into chunks of
    at most ``max_size`` bytes. The frame's last datagram is always shorter than ``max_size``
    (a full-size last chunk is split 1 byte short), since receivers take a short datagram as the
    end of a frame. ``b''.join(packetize(n)) == b''.join(n)``."""
    out, body = [], bytearray()
    for nal in nals:
        t = nal_type(nal)
        if t in (NAL_SPS, NAL_PPS):
            if body:  # keep stream order
                out += _chunks(bytes(body), max_size)
                body = bytearray()
            if len(nal) >= max_size:
                raise InputError(f"parameter set of {len(nal)} B does not fit a datagram")
            out.append(bytes(nal))
        else:
            body += nal
    if body:
        out += _chunks(bytes(body), max_size)
    return out


def _chunks(data: bytes, n: int) -> list[bytes]:
    out = [data[i:i + n] for i in range(0, len(data), n)]
    if len(out[-1]) == n:
        last = out.pop()
        out += [last[:-1], last[-1:]]
    return out


class FrameAssembler:
    """Receiver side of :func:`packetize`: collects datagrams and returns a whole access unit
    (SPS/PPS included) when a datagram shorter than ``max_size`` closes a buffer that holds a
    slice. A buffer that grows past ``max_bytes`` without closing (a lost last datagram of a
    run of full ones) is dropped and counted in ``overflows``."""

    def __init__(self, max_size: int = VIDEO_DATAGRAM_MAX, max_bytes: int = 4 << 20):
        self.max_size, self.max_bytes = max_size, max_bytes
        self._buf = bytearray()
        self._t_first: float | None = None
        self.overflows = 0

    def feed(self, datagram: bytes, t: float = 0.0):
        """Add one datagram (received at ``t``); returns ``(access_unit, t_first, t_last)`` or None."""
        if not self._buf:
            self._t_first = t
        self._buf += datagram
        if len(self._buf) > self.max_bytes:
            self._buf = bytearray()
            self.overflows += 1
            return None
        if len(datagram) >= self.max_size:
            return None
        if not _has_slice(self._buf):
            return None
        au, t0 = bytes(self._buf), self._t_first
        self._buf = bytearray()
        return au, t0, t


def _has_slice(buf: bytes) -> bool:
    for m in _START.finditer(buf):
        i = m.end()
        if i < len(buf) and (buf[i] & 0x1F) in (NAL_SLICE, NAL_IDR):
            return True
    return False


class AnnexBEncoder:
    """libx264 through PyAV, configured like the Tello's stream: yuv420p, no B-frames
    (zerolatency), a fixed GOP with SPS and PPS repeated before every IDR
    (``repeat-headers=1``), VBV-capped bitrate. ``encode(rgb)`` returns the frame's NAL units
    (Annex-B, start codes included)."""

    def __init__(self, width: int = STREAM_WIDTH, height: int = STREAM_HEIGHT, fps: int = 30,
                 bitrate_bps: int = 3_000_000, gop_frames: int | None = None, preset: str = "ultrafast"):
        import av

        if width % 2 or height % 2:
            raise InputError(f"H.264 4:2:0 needs an even frame size, got {width}x{height}")
        self.width, self.height, self.fps = int(width), int(height), int(fps)
        self.gop_frames = int(gop_frames or fps)
        kbps = max(1, int(bitrate_bps) // 1000)
        enc = av.CodecContext.create("libx264", "w")
        enc.width, enc.height, enc.pix_fmt = self.width, self.height, "yuv420p"
        enc.time_base = fractions.Fraction(1, self.fps)
        enc.framerate = fractions.Fraction(self.fps, 1)
        enc.bit_rate = int(bitrate_bps)
        enc.gop_size = self.gop_frames
        enc.thread_count = 1
        enc.options = {
            "preset": preset, "tune": "zerolatency",
            "x264-params": (f"keyint={self.gop_frames}:min-keyint={self.gop_frames}:scenecut=0:"
                            f"bframes=0:threads=1:repeat-headers=1:aud=0:"
                            f"vbv-maxrate={kbps}:vbv-bufsize={kbps}"),
        }
        self._enc = enc
        self._pts = 0
        self.frames = 0
        self.bytes_out = 0

    def encode(self, rgb: np.ndarray) -> list[bytes]:
        import av

        f = np.asarray(rgb)
        if f.dtype != np.uint8 or f.shape != (self.height, self.width, 3):
            raise InputError(f"encoder: expected uint8 ({self.height}, {self.width}, 3), got {f.dtype} {f.shape}")
        vf = av.VideoFrame.from_ndarray(np.ascontiguousarray(f), format="rgb24").reformat(format="yuv420p")
        vf.pts = self._pts
        self._pts += 1
        data = b"".join(bytes(p) for p in self._enc.encode(vf))
        self.frames += 1
        self.bytes_out += len(data)
        return split_annexb(data)

    def close(self) -> None:
        self._enc = None


class H264Decoder:
    """PyAV's h264 decoder fed whole access units (from :class:`FrameAssembler`). ``decode``
    returns decoded ``av.VideoFrame``s; corrupt input is counted in ``errors``, never raised."""

    def __init__(self):
        import av

        self._av = av
        self._dec = av.CodecContext.create("h264", "r")
        self._dec.thread_count = 1
        self.errors = 0

    def decode(self, access_unit: bytes) -> list:
        av = self._av
        try:
            return list(self._dec.decode(av.Packet(access_unit)))
        except (av.error.InvalidDataError, av.error.FFmpegError, ValueError):
            self.errors += 1
            return []
