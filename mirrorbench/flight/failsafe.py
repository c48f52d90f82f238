"""What owns the wire when something goes wrong: the command channel, the landing with its retry
timer, and the kill switch (a key, SIGINT / SIGTERM / SIGHUP, the interpreter's exit).

- :class:`CommandChannel`: commands that never hold the control loop. On a link that can send
  without waiting (:meth:`TelloClient.begin_command <mirrorbench.flight.tello_client.TelloClient.begin_command>`)
  a command returns at once and its reply is polled once per tick; on a drone whose commands
  block (the lock-step simulation, where a command takes simulated time only) the reply is there
  when ``begin`` returns, so the simulation flies exactly as before.
- :class:`Lander`: ``land`` until the drone is down. Sent after ``rc 0 0 0 0``; re-sent every
  ``land_retry_s`` while it is refused, its reply timed out, or a fresh state shows no descent;
  an ``ok`` counts unless a fresh state still shows the drone up (a late reply to an earlier
  command can be taken for the land's: the SDK's replies carry no id), and so does a state that
  shows it down (``h <= landed_h_cm``) for :data:`ON_GROUND_S` (a lost reply; a refused land on
  the floor, which may be a takeoff spooling up); after ``land_retries``
  failed tries it also descends with rc, and gives up :data:`RC_DESCENT_S` later. It never loops:
  :meth:`Lander.step` runs once per control tick, so nothing in a landing outlasts a tick.
- :class:`Supervisor`: the kill switch. On a non-blocking link a watcher thread acts on the wire
  at once, whatever the control loop is doing: the first SIGINT / SIGTERM / SIGHUP sends
  ``rc 0 0 0 0`` + ``land``, a second SIGINT ``emergency`` (motors off), the kill key
  ``emergency``. Signals reach the watcher through :func:`signal.set_wakeup_fd` (written by the
  C-level handler, so not even a long computation in the main thread delays it). The Python-level
  handler only counts, for the state machine, which lands (``interrupted``) or stops
  (``killed``) on its next tick. While a flight runs an ``atexit`` hook sends ``rc 0 0 0 0`` +
  ``land`` if the interpreter exits before the landing ended. After ``emergency`` nothing more
  is sent.
"""

from __future__ import annotations

import atexit
import contextlib
import os
import select
import signal
import stat
import sys
import threading
from collections import deque

from mirrorbench.errors import InputError

#: A land is working when the state's ``h`` fell by this within ``land_retry_s`` (cm).
LAND_DESCENT_CM = 5
#: While a land's reply may still come, the state must show the drone down this long (s).
ON_GROUND_S = 3.0
#: After ``land_retries`` failed lands: descend with this rc (as before), for at most this long.
RC_DESCENT = (0, 0, -40, 0)
RC_DESCENT_S = 15.0
#: After ``emergency`` (motors off): wait this long for the state to show the drone on the floor.
KILL_SETTLE_S = 3.0
#: Signals that land the drone (a second SIGINT: emergency).
LAND_SIGNALS = tuple(s for s in (getattr(signal, n, None) for n in ("SIGINT", "SIGTERM", "SIGHUP")) if s is not None)


def no_valid_imu(text: str) -> bool:
    """The Tello's answer when it has lost its state estimate (``error No valid imu``)."""
    return "no valid imu" in str(text).lower()


class CommandChannel:
    """``begin(text, timeout_s) -> PendingReply`` for any drone (see the module docstring)."""

    def __init__(self, drone):
        self.drone = drone
        self.nonblocking = callable(getattr(drone, "begin_command", None))

    def begin(self, text: str, timeout_s: float | None = None):
        from mirrorbench.flight.drone import PendingReply

        if self.nonblocking:
            return self.drone.begin_command(text, timeout_s)
        return PendingReply.answered(self.drone.command(text, timeout_s))


class Lander:
    """``land`` until the drone is on the ground (see the module docstring). ``on_reply(text,
    reply)`` and ``on_event(text)`` report to the strategy's log. Thread-safe: the supervisor's
    watcher may :meth:`send` while the control loop :meth:`step`\\ s."""

    def __init__(self, chan: CommandChannel, drone, params, on_reply=None, on_event=None):
        self.chan, self.drone, self.P = chan, drone, params
        self.on_reply = on_reply or (lambda text, rep: None)
        self.on_event = on_event or (lambda text: None)
        self._lock = threading.RLock()
        self.first_send_t: float | None = None
        self.last_send_t: float | None = None
        self.sends = 0
        self.tries = 0          # failed tries (refused or timed out)
        self.pending = None
        self.ok_t: float | None = None
        self.failed = False     # the last land was refused or timed out
        self.descent_t: float | None = None
        self.disabled = False   # after emergency: never land again
        self.outcome: str | None = None  # 'landed' | 'gave_up'
        self._h: deque = deque(maxlen=64)
        self._down_t: float | None = None  # since when the state shows the drone down

    @property
    def started(self) -> bool:
        return self.first_send_t is not None

    def send(self, with_rc: bool = True, why: str = "") -> bool:
        """Send ``land`` now (after ``rc 0 0 0 0`` with ``with_rc``). False when the landing is
        over, disabled, or the send failed (the link is not up)."""
        with self._lock:
            if self.disabled or self.outcome is not None:
                return False
            t = float(self.drone.now())
            try:
                if with_rc:
                    self.drone.rc(0, 0, 0, 0)
                self.pending = self.chan.begin("land", self.P.land_timeout_s)
            except Exception as e:  # noqa: BLE001 - a dead link must not stop the caller
                self.on_event(f"land not sent ({type(e).__name__}: {e})")
                self.first_send_t = t if self.first_send_t is None else self.first_send_t
                self.last_send_t, self.pending, self.failed = t, None, True
                self.tries += 1  # a failed try: retried on the timer, bounded as any other
                return False
            if self.first_send_t is None:
                self.first_send_t = t
            self.last_send_t = t
            self.sends += 1
            self.failed, self.ok_t = False, None
            if why:
                self.on_event(f"land sent ({why})")
            return True

    def _descending(self, now: float) -> bool:
        recent = [h for t, h in self._h if t >= now - self.P.land_retry_s - 0.2]
        return len(recent) >= 2 and max(recent) - recent[-1] >= LAND_DESCENT_CM

    def step(self, st) -> tuple[str, tuple | None]:
        """One control tick of the landing, with the latest state: ``(status, rc)``; status
        'landed', 'landing' or 'gave_up'; rc the descent rc to send, or None (send none)."""
        with self._lock:
            if self.outcome is not None:
                return self.outcome, None
            if self.disabled:  # emergency: the motors are off, no land can help any more
                return "gave_up", None
            P = self.P
            now = float(self.drone.now())
            if self.pending is not None:
                rep = self.pending.poll()
                if rep is not None:
                    self.pending = None
                    self.on_reply("land", rep)
                    if rep.ok:
                        self.ok_t = now
                    elif not rep.superseded:
                        self.failed = True
                        self.tries += 1
                        self.on_event(f"land failed ({'timeout' if rep.timed_out else rep.text}), try {self.tries}")
            fresh = st is not None and st.age_s < P.state_stale_hold_s
            if fresh:
                self._h.append((float(st.received_at_s), int(st.h)))
            down = st is not None and st.age_s < P.state_stale_land_s and st.h <= P.landed_h_cm
            self._down_t = (self._down_t if self._down_t is not None else now) if down else None
            # down: at once when no land is awaited and none failed; else only after ON_GROUND_S (the
            # land's reply may still come; a refused land on the floor may be a takeoff spooling up)
            on_ground = down and ((self.pending is None and not self.failed) or now - self._down_t >= ON_GROUND_S)
            if on_ground or (self.ok_t is not None and not (fresh and st.h > P.landed_h_cm)):
                self.outcome = "landed"
                return self.outcome, None
            if self.last_send_t is None:
                return "landing", None
            due = now - self.last_send_t >= P.land_retry_s - 1e-9
            if due and not down and not self._descending(now) and (self.failed or fresh) and not self.disabled:
                self.send(with_rc=self.descent_t is None)
            if self.tries > P.land_retries:
                if self.descent_t is None:
                    self.descent_t = now
                    self.on_event(f"land failed {self.tries} times: descending with rc as well")
                if now - self.descent_t > RC_DESCENT_S:
                    self.outcome = "gave_up"
                    return self.outcome, None
                return "landing", RC_DESCENT
            return "landing", None


class Supervisor:
    """The kill switch and the exit path of one flight (see the module docstring).

    ``kill_keys``: bytes any of which, read from ``key_fd``, is the kill key. ``on_event``: the
    strategy's log. Read by the strategy: ``interrupts`` (SIGINT/SIGTERM/SIGHUP counted by the
    Python handler), ``kill`` (None, 'kill_key' or 'second_interrupt'), ``emergency_sent``.
    ``active``: False once the flight is over (nothing is sent after that). ``on_key_bytes``: None,
    or a callable given every read from ``key_fd`` (manual flight, :mod:`mirrorbench.flight.manual`:
    it decodes the keys and answers whether the kill key was among them) instead of ``kill_keys``."""

    def __init__(self, chan: CommandChannel, lander: Lander, kill_keys: bytes = b"", key_fd: int | None = None,
                 on_event=None):
        self.chan, self.lander = chan, lander
        self.kill_keys = bytes(kill_keys or b"")
        self.key_fd = key_fd
        self.on_event = on_event or (lambda text: None)
        self.on_key_bytes = None  # manual flight: gets every read; returns True when it held the kill key
        self.interrupts = 0
        self.sigints = 0
        self.kill: str | None = None
        self.emergency_sent = False
        self.active = True
        self._lock = threading.RLock()
        self._wire_sigints = 0
        self._stop = threading.Event()

    # ------------------------------------------------------------------ actions
    def emergency(self, reason: str) -> None:
        """``emergency`` now (motors off), once; no ``land`` after it."""
        with self._lock:
            if self.emergency_sent:
                return
            self.emergency_sent = True
            self.lander.disabled = True
            try:
                self.chan.begin("emergency")
                self.on_event(f"emergency sent ({reason})")
            except Exception as e:  # noqa: BLE001
                self.on_event(f"emergency not sent ({reason}): {type(e).__name__}: {e}")

    def _wire_signal(self, signum: int) -> None:
        """The watcher's action on a signal (non-blocking links only)."""
        if not self.active or signum not in LAND_SIGNALS:
            return
        if signum == signal.SIGINT:
            self._wire_sigints += 1
            if self._wire_sigints >= 2:
                self.emergency("second_interrupt")
                return
        if not self.emergency_sent:
            self.lander.send(with_rc=True, why=signal.Signals(signum).name)

    def _key(self) -> None:
        if self.kill is None:
            self.kill = "kill_key"
        if self.chan.nonblocking and self.active:
            self.emergency("kill_key")

    def _handler(self, signum, frame) -> None:  # the Python-level handler: counts only
        self.interrupts += 1
        if signum == signal.SIGINT:
            self.sigints += 1
            if self.sigints >= 2 and self.kill is None:
                self.kill = "second_interrupt"

    def _at_exit(self) -> None:
        if self.active and self.chan.nonblocking and not self.emergency_sent and self.lander.outcome is None:
            self.lander.send(with_rc=True, why="exit")

    # ------------------------------------------------------------------ install
    def install(self):
        """Install the signal handlers, the wakeup pipe + watcher (non-blocking links), the key
        watcher and the atexit hook; returns the callable that undoes all of it."""
        undo = []
        main = threading.current_thread() is threading.main_thread()
        wake_r = None
        if main:
            old = {}
            for sig in LAND_SIGNALS:
                try:
                    old[sig] = signal.signal(sig, self._handler)
                except (ValueError, OSError):
                    pass

            def restore_handlers():
                for sig, h in old.items():
                    signal.signal(sig, h)

            undo.append(restore_handlers)
            if self.chan.nonblocking:
                r, w = os.pipe()
                os.set_blocking(r, False)
                os.set_blocking(w, False)
                try:
                    old_fd = signal.set_wakeup_fd(w, warn_on_full_buffer=False)
                except (ValueError, OSError):
                    os.close(r)
                    os.close(w)
                else:
                    wake_r = r

                    def restore_wakeup(r=r, w=w, old_fd=old_fd):
                        signal.set_wakeup_fd(old_fd)
                        os.close(r)
                        os.close(w)

                    undo.append(restore_wakeup)
        if wake_r is not None or self.key_fd is not None:
            self._stop.clear()
            th = threading.Thread(target=self._watch, args=(wake_r,), name="flight-supervisor", daemon=True)
            th.start()

            def stop_watcher():
                self._stop.set()
                th.join(timeout=2.0)

            undo.insert(0, stop_watcher)  # stopped before the pipe closes
        atexit.register(self._at_exit)
        undo.append(lambda: atexit.unregister(self._at_exit))

        def restore():
            for fn in undo:
                with contextlib.suppress(Exception):
                    fn()

        return restore

    def _watch(self, wake_r) -> None:
        key_fd = self.key_fd
        while not self._stop.is_set():
            fds = [fd for fd in (wake_r, key_fd) if fd is not None]
            if not fds:
                return
            try:
                ready, _, _ = select.select(fds, [], [], 0.1)
            except (OSError, ValueError):
                return
            for fd in ready:
                try:
                    data = os.read(fd, 256)
                except BlockingIOError:
                    continue
                except OSError:
                    data = b""
                if fd == wake_r:
                    for signum in data:
                        self._wire_signal(signum)
                elif not data:
                    key_fd = None  # end of input: no more keys
                elif self.on_key_bytes is not None:
                    if self.on_key_bytes(data):
                        self._key()
                elif self.kill_keys and any(k in data for k in self.kill_keys):
                    self._key()


# --------------------------------------------------------------------------- the kill key
def kill_key_bytes(name: str | None) -> bytes:
    """``--kill-key``: 'space' (default) or one printable character (a letter in either case)."""
    name = "space" if name is None else str(name)
    if name.lower() == "space" or name == " ":
        return b" "
    if len(name) == 1 and name.isprintable() and name.isascii():
        return bytes({ord(name.lower()), ord(name.upper())})
    raise InputError(f"--kill-key {name!r}: allowed 'space' or one printable character (e.g. k)")


@contextlib.contextmanager
def key_input(stream=None):
    """Yield a file descriptor to read key presses from, or None: ``stream`` (default stdin) when
    it is a terminal (put in cbreak mode: one key at a time, no echo, Ctrl-C still a signal;
    restored on exit) or a pipe / socket (tests write keys to it); else None."""
    stream = sys.stdin if stream is None else stream
    try:
        fd = stream.fileno()
        mode = os.fstat(fd).st_mode
    except (AttributeError, OSError, ValueError):
        yield None
        return
    if os.isatty(fd):
        import termios
        import tty

        try:
            old = termios.tcgetattr(fd)
            tty.setcbreak(fd)
        except termios.error:
            yield None
            return
        try:
            yield fd
        finally:
            termios.tcsetattr(fd, termios.TCSADRAIN, old)
    elif stat.S_ISFIFO(mode) or stat.S_ISSOCK(mode):
        yield fd
    else:
        yield None
