"""Our own Tello SDK client (stdlib sockets + PyAV) behind the flight module's ``Drone`` interface.

Three receive paths, each its own daemon thread, and one command channel:

- **commands** go out from an ephemeral local port (the Tello answers to the sender's port, as
  the SDK's own ``Tello3.py`` sample relies on), so nothing binds 8889 and the client can share a
  host with an emulator. The channel never blocks: :meth:`TelloLink.begin` sends and returns the
  command in flight, whose reply a reader thread fills in and :meth:`TelloLink.poll` hands out
  (waiting at most what the caller allows); the blocking :meth:`TelloLink.command` is ``begin`` +
  ``poll``. One command is in flight at a time: a reply that arrives while none is (a late one)
  is logged as stale and never taken for the next command, and a command sent before the
  previous one's reply came *supersedes* it (the SDK's replies carry no id, so that reply can
  no longer be told apart: the earlier command counts as unanswered). Replies are accepted only
  from the drone's address. Commands that move the drone are never re-sent after a lost reply
  (a lost ``forward 40`` reply must not become a second 40 cm move); retry-safe ones
  (``command``, ``streamon``, queries ...) are re-sent at most ``retries`` times, and only on a
  timeout.
- **state** datagrams on ``state_port`` are parsed with djitellopy's typing
  (:func:`~mirrorbench.flight.sdk.parse_state`) and stamped with ``time.monotonic()``.
- **video** datagrams on ``video_port`` are reassembled into access units and decoded with
  PyAV; only the newest decoded frame is kept (a slow consumer gets fresh frames, not a backlog),
  with its index and reception time.
- **keepalive**: the last ``rc`` is re-sent every ``rc_keepalive_s`` when the application has
  sent none (the drone lands by itself after 15 s without a command); once the application has
  been silent for ``rc_stall_s`` the keepalive sends ``rc 0 0 0 0`` instead, so a stalled control
  loop leaves the drone hovering, not drifting on its last stick; and once it has been silent for
  ``keepalive_max_silence_s`` (3 s, well under the 15 s) the keepalive stops, so the Tello's own
  no-command auto-land takes over from a control loop that hangs. It sends nothing while a reply
  is awaited, and nothing ever again after ``land`` or ``emergency`` (from then on only the
  application's own commands go out).

Times are ``time.monotonic()`` seconds. Ports and the bind address are configurable, so tests
run the client against the emulator on loopback without root.
"""

from __future__ import annotations

import socket
import threading
import time
from dataclasses import dataclass, field

import numpy as np

from mirrorbench.errors import InputError
from mirrorbench.flight import sdk


@dataclass
class ClientStats:
    """Counters of one session (reported in the flight log's summary)."""

    commands: int = 0
    replies: int = 0
    timeouts: int = 0
    retries: int = 0
    stale_replies_flushed: int = 0
    rc_sent: int = 0
    keepalives: int = 0
    state_datagrams: int = 0
    video_datagrams: int = 0
    video_frames: int = 0
    video_decode_errors: int = 0
    superseded: int = 0
    first_state_s: float | None = None
    first_frame_s: float | None = None


@dataclass(frozen=True)
class RawReply:
    """One command exchange: ``text`` ('' when it timed out), ``latency_s`` send -> reply;
    ``superseded``: another command was sent before its reply came (counted as timed out)."""

    command: str
    text: str
    ok: bool
    timed_out: bool
    latency_s: float
    attempts: int = 1
    superseded: bool = False


class InFlight:
    """A command sent on a :class:`TelloLink`: its parsed command, send time, reply deadline,
    attempt number, and ``result`` (the :class:`RawReply`) once answered / timed out / superseded."""

    __slots__ = ("cmd", "t_sent", "deadline", "attempt", "result")

    def __init__(self, cmd, t_sent: float, deadline: float, attempt: int = 1, result: RawReply | None = None):
        self.cmd, self.t_sent, self.deadline, self.attempt, self.result = cmd, t_sent, deadline, attempt, result


@dataclass(frozen=True)
class RawFrame:
    """A decoded video frame: BGR uint8 (H, W, 3), its index in the stream (counted from 0 by
    this client), the reception time of the datagram that completed it, and of its first one."""

    image: np.ndarray
    index: int
    t_received_s: float
    t_first_datagram_s: float


@dataclass
class _Latest:
    cond: threading.Condition = field(default_factory=threading.Condition)
    value: object = None
    serial: int = 0


#: After this long without an rc or command from the application the keepalive stops, so the
#: Tello's own 15 s no-command auto-land (SDK 3.0 guide, "Safety Function") takes over.
KEEPALIVE_MAX_SILENCE_S = 3.0


def _udp(bind_ip: str, port: int, rcvbuf: int | None = None) -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    if rcvbuf:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, rcvbuf)
    s.bind((bind_ip, port))
    return s


class TelloLink:
    """The SDK transport without any flight logic: commands, state, video, keepalive.

    Parameters
    ----------
    host : the drone's address (192.168.10.1 for a real Tello; an emulator's address in tests).
    cmd_port, state_port, video_port : the drone's command port and our state/video ports.
    local_ip : the address our sockets bind to ("0.0.0.0": every interface).
    retries : extra sends of a retry-safe command after a timeout (motion commands: never).
    rc_keepalive_s, rc_stall_s, keepalive_max_silence_s : the keepalive (module docstring).
    """

    def __init__(self, host: str = sdk.TELLO_HOST, cmd_port: int = sdk.CMD_PORT,
                 state_port: int = sdk.STATE_PORT, video_port: int = sdk.VIDEO_PORT,
                 local_ip: str = "0.0.0.0", retries: int = 2, reply_timeout_s: float = 7.0,
                 rc_keepalive_s: float = 0.5, rc_stall_s: float = 1.0, clock=time.monotonic,
                 keepalive_max_silence_s: float = KEEPALIVE_MAX_SILENCE_S):
        self.host, self.cmd_port = host, int(cmd_port)
        self.state_port, self.video_port = int(state_port), int(video_port)
        self.local_ip, self.retries = local_ip, int(retries)
        self.reply_timeout_s = float(reply_timeout_s)
        self.rc_keepalive_s, self.rc_stall_s = float(rc_keepalive_s), float(rc_stall_s)
        self.keepalive_max_silence_s = float(keepalive_max_silence_s)
        self.clock = clock
        self.stats = ClientStats()
        self.log: list[dict] = []  # every exchange: {t_s, event, text, ...}
        self._chan = threading.Condition(threading.RLock())  # the command in flight, its reply
        self._inflight: InFlight | None = None
        self._log_lock = threading.Lock()
        self._state = _Latest()
        self._frame = _Latest()
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self._cmd_sock = self._state_sock = self._video_sock = None
        self._last_rc: tuple[int, int, int, int] = (0, 0, 0, 0)
        self._last_app_rc_t = -np.inf
        self._last_app_t = -np.inf  # the application's last rc or command
        self._last_sent_t = -np.inf
        self._keepalive_quiet = False
        self.keepalive_enabled = False
        self._t_open = None

    # ------------------------------------------------------------------ lifecycle
    def open(self) -> None:
        """Bind the sockets and start the receive and keepalive threads."""
        if self._cmd_sock is not None:
            return
        try:
            self._cmd_sock = _udp(self.local_ip, 0)
            self._state_sock = _udp(self.local_ip, self.state_port)
            self._video_sock = _udp(self.local_ip, self.video_port, rcvbuf=8 << 20)
        except OSError as e:
            self.close()
            raise InputError(f"Tello client: cannot bind {self.local_ip} (state port {self.state_port}, "
                             f"video port {self.video_port}): {e}") from e
        for s in (self._cmd_sock, self._state_sock, self._video_sock):
            s.settimeout(0.2)
        self._t_open = self.clock()
        for target, name in ((self._reply_loop, "tello-replies"), (self._state_loop, "tello-state"),
                             (self._video_loop, "tello-video"), (self._keepalive_loop, "tello-keepalive")):
            t = threading.Thread(target=target, name=name, daemon=True)
            t.start()
            self._threads.append(t)

    def close(self) -> None:
        """Stop the threads and close the sockets (never sends anything)."""
        self._stop.set()
        for t in self._threads:
            t.join(timeout=2.0)
        self._threads.clear()
        for s in (self._cmd_sock, self._state_sock, self._video_sock):
            if s is not None:
                s.close()
        self._cmd_sock = self._state_sock = self._video_sock = None

    def _record(self, event: str, text: str, **kw) -> None:
        with self._log_lock:
            self.log.append({"t": self.clock(), "event": event, "text": text, **kw})

    # ------------------------------------------------------------------ commands
    def _reply_loop(self) -> None:
        """Fill in the reply of the command in flight; anything else is a stale (late) reply."""
        s = self._cmd_sock
        while not self._stop.is_set():
            try:
                data, addr = s.recvfrom(2048)
            except (TimeoutError, socket.timeout):
                continue
            except OSError:
                return
            text, t = data.decode("utf-8", "replace").strip(), self.clock()
            if addr[0] != self.host:
                self._record("foreign_reply", text, source=addr[0])
                continue
            with self._chan:
                o = self._inflight
                if o is not None and o.result is None and t >= o.deadline:
                    self._time_out(o, t)
                if o is not None and o.result is None:
                    lat = t - o.t_sent
                    o.result = RawReply(o.cmd.text, text, sdk.reply_is_ok(text), False, lat, o.attempt)
                    self._inflight = None
                    self.stats.replies += 1
                    self._record("reply", text, command=o.cmd.text, latency_s=lat)
                else:
                    self.stats.stale_replies_flushed += 1
                    self._record("stale_reply", text, source=addr[0])
                self._chan.notify_all()

    def _time_out(self, o: InFlight, t: float) -> None:
        o.result = RawReply(o.cmd.text, "", False, True, t - o.t_sent, o.attempt)
        if self._inflight is o:
            self._inflight = None
        self.stats.timeouts += 1
        self._record("timeout", o.cmd.text, latency_s=t - o.t_sent)

    def _send(self, text: str) -> None:
        self._cmd_sock.sendto(text.encode("utf-8"), (self.host, self.cmd_port))
        self._last_sent_t = self.clock()

    def begin(self, text: str, timeout_s: float | None = None, attempt: int = 1) -> InFlight:
        """Send one command now and return it in flight (never waits). Validated first
        (:func:`sdk.parse_command`): a command the SDK would reject raises
        :class:`~mirrorbench.flight.sdk.CommandError`, nothing is sent. A command without a reply
        (``rc``, ``emergency``) comes back answered. A command still awaiting its reply is
        superseded (see the module docstring). ``land`` and ``emergency`` end the keepalive."""
        cmd = sdk.parse_command(text)
        timeout_s = self.reply_timeout_s if timeout_s is None else float(timeout_s)
        if cmd.name == "rc":
            self.rc(*cmd.args)
            t = self.clock()
            return InFlight(cmd, t, t, attempt, RawReply(cmd.text, "", True, False, 0.0, attempt))
        with self._chan:
            t0 = self.clock()
            o = self._inflight
            if o is not None and o.result is None:
                o.result = RawReply(o.cmd.text, "", False, True, t0 - o.t_sent, o.attempt, superseded=True)
                self.stats.superseded += 1
                self._record("superseded", o.cmd.text, by=cmd.text)
                self._chan.notify_all()
            self._inflight = None
            if cmd.name in ("land", "emergency") and self.keepalive_enabled:
                self.keepalive_enabled = False
                self._record("keepalive_off", f"after {cmd.name}")
            self._send(cmd.text)
            self._last_app_t = t0
            self.stats.commands += 1
            self._record("cmd", cmd.text, attempt=attempt)
            new = InFlight(cmd, t0, t0 + timeout_s, attempt)
            if not cmd.replies:
                new.result = RawReply(cmd.text, "", True, False, 0.0, attempt)
            else:
                self._inflight = new
            return new

    def poll(self, o: InFlight, wait_s: float = 0.0) -> RawReply | None:
        """The reply of ``o`` once it came, timed out or was superseded; None while it may still
        come (waits at most ``wait_s`` for it, never past its deadline)."""
        with self._chan:
            end = self.clock() + max(0.0, float(wait_s))
            while o.result is None:
                now = self.clock()
                if now >= o.deadline:
                    self._time_out(o, now)
                    break
                left = min(end, o.deadline) - now
                if left <= 0:
                    break
                self._chan.wait(min(left, 0.2))
            return o.result

    def awaiting_reply(self) -> bool:
        """A command is in flight and its reply may still come."""
        o = self._inflight
        return o is not None and o.result is None and self.clock() < o.deadline

    def command(self, text: str, timeout_s: float | None = None) -> RawReply:
        """Send one command and wait for its reply (``timeout_s``, default ``reply_timeout_s``):
        :meth:`begin` + :meth:`poll`. Only retry-safe commands are re-sent, only after a
        timeout, at most ``retries`` times."""
        cmd = sdk.parse_command(text)
        attempts = 1 + (self.retries if (cmd.retry_safe and cmd.replies) else 0)
        r = None
        for attempt in range(1, attempts + 1):
            r = self.poll(self.begin(cmd.text, timeout_s, attempt), wait_s=float("inf"))
            if not r.timed_out or r.superseded:
                return r
            if attempt < attempts:
                self.stats.retries += 1
        return r

    def rc(self, lr: int, fb: int, ud: int, yaw: int) -> None:
        """Send ``rc a b c d`` (clamped to +-100, no reply)."""
        self._send_rc(tuple(int(max(-100, min(100, round(v)))) for v in (lr, fb, ud, yaw)), app=True)

    def _send_rc(self, vals, app: bool) -> None:
        text = "rc %d %d %d %d" % vals
        self._cmd_sock.sendto(text.encode("ascii"), (self.host, self.cmd_port))
        t = self.clock()
        self._last_sent_t = t
        self._last_rc = vals
        if app:
            self._last_app_rc_t = self._last_app_t = t
        self.stats.rc_sent += 1

    def _keepalive_loop(self) -> None:
        while not self._stop.wait(0.05):
            if not self.keepalive_enabled or self._cmd_sock is None:
                continue
            now = self.clock()
            if now - self._last_sent_t < self.rc_keepalive_s or self.awaiting_reply():
                continue  # recent traffic, or a command is waiting for its reply: an rc would not help
            silent = now - self._last_app_t
            if silent >= self.keepalive_max_silence_s:  # the application hangs: let the Tello land itself
                if not self._keepalive_quiet:
                    self._keepalive_quiet = True
                    self._record("keepalive_stopped", f"application silent for {silent:.1f} s")
                continue
            self._keepalive_quiet = False
            try:
                vals = self._last_rc if now - self._last_app_rc_t < self.rc_stall_s else (0, 0, 0, 0)
                self._send_rc(vals, app=False)
                self.stats.keepalives += 1
                self._record("keepalive", "rc %d %d %d %d" % vals)
            except OSError:
                pass

    # ------------------------------------------------------------------ state
    def _datagrams(self, sock, size: int):
        """``(data, received_at)`` of each datagram from the drone's host on ``sock`` until
        stopped or the socket closes (timeouts only re-check the stop flag)."""
        while not self._stop.is_set():
            try:
                data, addr = sock.recvfrom(size)
            except (TimeoutError, socket.timeout):
                continue
            except OSError:
                return
            if addr[0] == self.host:
                yield data, self.clock()

    def _state_loop(self) -> None:
        for data, t in self._datagrams(self._state_sock, 2048):
            fields = sdk.parse_state(data)
            if not fields:
                continue
            self.stats.state_datagrams += 1
            if self.stats.first_state_s is None:
                self.stats.first_state_s = t - self._t_open
            with self._state.cond:
                self._state.value = (fields, data.decode("ascii", "replace"), t)
                self._state.serial += 1
                self._state.cond.notify_all()

    def latest_state(self):
        """``(fields, raw_text, received_at)`` of the newest state datagram, or None."""
        with self._state.cond:
            return self._state.value

    def wait_state(self, timeout_s: float):
        """Block until a state datagram arrives (or one is already there); None on timeout."""
        with self._state.cond:
            self._state.cond.wait_for(lambda: self._state.value is not None, timeout=timeout_s)
            return self._state.value

    # ------------------------------------------------------------------ video
    def _video_loop(self) -> None:
        asm, dec = sdk.FrameAssembler(), None
        index = 0
        for data, t in self._datagrams(self._video_sock, 65536):
            self.stats.video_datagrams += 1
            au = asm.feed(data, t)
            if au is None:
                continue
            if dec is None:
                dec = sdk.H264Decoder()
            for vf in dec.decode(au[0]):
                img = vf.to_ndarray(format="bgr24")
                frame = RawFrame(img, index, t, au[1])
                index += 1
                self.stats.video_frames += 1
                if self.stats.first_frame_s is None:
                    self.stats.first_frame_s = t - self._t_open
                with self._frame.cond:
                    self._frame.value = frame
                    self._frame.serial += 1
                    self._frame.cond.notify_all()
            self.stats.video_decode_errors = dec.errors

    def newest_frame(self, after_index: int = -1, timeout_s: float = 0.0) -> RawFrame | None:
        """The newest decoded frame whose index is above ``after_index``, waiting up to
        ``timeout_s``; None if none arrived (older frames are never returned)."""
        def fresh():
            f = self._frame.value
            return f is not None and f.index > after_index
        with self._frame.cond:
            if not fresh():
                self._frame.cond.wait_for(fresh, timeout=max(0.0, timeout_s))
            return self._frame.value if fresh() else None


# --------------------------------------------------------------------------- the Drone
class TelloClient:
    """A real Tello (or the emulator) behind the flight module's ``Drone`` protocol.

    Its clock (:meth:`now`, and every frame / state / reply time) is ``time.monotonic()`` counted
    from the client's creation, so a flight's times start near 0 as in simulation.

    ``command`` never re-sends (``Drone`` contract); only :meth:`connect` repeats ``command``
    (entering SDK mode twice is harmless) up to ``connect_tries`` times. :meth:`begin_command`
    sends without waiting (the strategy polls the reply once per tick). ``camera``: the
    :class:`~mirrorbench.optics.camera.CameraModel` of the 960x720 stream (default: the Tello's).
    """

    def __init__(self, host: str = sdk.TELLO_HOST, cmd_port: int = sdk.CMD_PORT,
                 state_port: int = sdk.STATE_PORT, video_port: int = sdk.VIDEO_PORT,
                 local_ip: str = "0.0.0.0", camera=None, connect_tries: int = 3,
                 rc_keepalive_s: float = 0.5, rc_stall_s: float = 1.0):
        t_origin = time.monotonic()
        self.link = TelloLink(host, cmd_port, state_port, video_port, local_ip=local_ip, retries=0,
                              rc_keepalive_s=rc_keepalive_s, rc_stall_s=rc_stall_s,
                              clock=lambda: time.monotonic() - t_origin)
        self.camera = camera
        self.connect_tries = int(connect_tries)
        self._last_index = -1
        self.speed_mps = 0.5

    # Drone protocol -----------------------------------------------------------
    def connect(self):
        """Enter SDK mode; starts the state stream, and sends ``port`` when the ports are not
        the SDK's defaults. Returns the :class:`~mirrorbench.flight.drone.Reply` of ``command``."""
        self.link.open()
        if self.camera is None:
            from mirrorbench.optics.camera import CameraModel

            self.camera = CameraModel.tello()
        r = None
        for _ in range(self.connect_tries):
            r = self.command("command", timeout_s=2.0)
            if not r.timed_out:
                break
        if r.ok and (self.link.state_port, self.link.video_port) != (sdk.STATE_PORT, sdk.VIDEO_PORT):
            self.command(f"port {self.link.state_port} {self.link.video_port}", timeout_s=2.0)
        if r.ok:
            self.link.wait_state(1.0)
            self.link.keepalive_enabled = True
        return r

    def now(self) -> float:
        return self.link.clock()

    def next_frame(self, timeout_s: float = 1.0):
        from mirrorbench.flight.drone import Frame

        f = self.link.newest_frame(self._last_index, timeout_s)
        if f is None:
            return None
        self._last_index = f.index
        return Frame(image=f.image, index=f.index, t_received_s=f.t_received_s, camera=self.camera)

    def state(self):
        from mirrorbench.flight.drone import TelloState

        s = self.link.latest_state()
        if s is None:
            return None
        fields, _, t = s
        return TelloState.from_fields(fields, received_at_s=t).with_age(self.now())

    def rc(self, lr: int, fb: int, ud: int, yaw: int) -> None:
        from mirrorbench.flight.drone import clamp_rc

        self.link.rc(*(clamp_rc(v) for v in (lr, fb, ud, yaw)))

    def begin_command(self, text: str, timeout_s: float | None = None):
        """Send one command now and return its :class:`~mirrorbench.flight.drone.PendingReply`
        (never waits, never re-sends). A command the SDK would reject (out of range, malformed)
        is not sent: its reply is the drone's reply text for it and the client's log says it was
        refused locally. ``timeout_s`` None: :func:`~mirrorbench.flight.drone.default_timeout_s`."""
        from mirrorbench.flight.drone import PendingReply, Reply, default_timeout_s

        try:
            cmd = sdk.parse_command(text)
        except sdk.CommandError as e:
            self.link._record("refused", str(text), reply=e.reply, why=e.why)
            return PendingReply.answered(Reply(str(text), e.reply or sdk.ERROR, 0.0))
        if cmd.name == "speed":
            self.speed_mps = cmd.args[0] / 100.0
        t = default_timeout_s(cmd.text, self.speed_mps) if timeout_s is None else timeout_s
        o = self.link.begin(cmd.text, timeout_s=t)

        def poll(wait_s: float):
            r = self.link.poll(o, wait_s)
            if r is None:
                return None
            is_value = (cmd.spec.kind == "read" and not r.timed_out
                        and not r.text.lower().startswith(("error", "unknown")))
            return Reply(cmd.text, r.text, r.latency_s, timed_out=r.timed_out, is_value=is_value,
                         superseded=r.superseded)

        return PendingReply(cmd.text, poll=poll)

    def command(self, text: str, timeout_s: float | None = None):
        """Send one command, wait for its reply, never re-send (:meth:`begin_command`, waited on)."""
        return self.begin_command(text, timeout_s).poll(float("inf"))

    def close(self) -> None:
        self.link.keepalive_enabled = False
        self.link.close()

    # conveniences -------------------------------------------------------------
    def takeoff(self):
        return self.command("takeoff")

    def land(self):
        return self.command("land")

    def stop(self):
        return self.command("stop")

    def emergency(self):
        return self.command("emergency")

    @property
    def stats(self) -> ClientStats:
        return self.link.stats
