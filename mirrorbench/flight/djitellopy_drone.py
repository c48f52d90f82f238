"""A stock djitellopy ``Tello`` behind the flight module's ``Drone`` interface, so an existing
djitellopy script can hand its ``Tello`` object to the landing strategy.

djitellopy is NOT a dependency of mirrorbench (its metadata pulls ``opencv-python``, a second cv2
next to the project's ``opencv-contrib-python-headless``): nothing here imports it. The adapter
duck-types the ``Tello`` object of djitellopy 2.5.0 and uses only its public methods:

- ``connect()`` (``command``, then it waits up to 1 s for the state), ``send_rc_control(lr, fb,
  ud, yaw)``, ``emergency()``, ``send_command_with_return(text, timeout)`` for every other command
  (sent ONCE: djitellopy's ``send_control_command`` would re-send ``takeoff``, a move or ``land``
  up to three times after a lost reply, and raises on an ``error`` reply);
- ``get_current_state()`` (or, without it, the ``get_pitch()`` ... ``get_battery()`` getters) and
  ``get_frame_read().frame`` (RGB arrays, handed out as BGR), both polled by a daemon thread every
  ``poll_s`` that stamps each new state dict and each new frame object with the time it appeared
  (djitellopy itself keeps no reception times) -- so a frozen stream or a lost state stream ages
  as on our own client, and the strategy's failsafes see it.

djitellopy keeps replies in a per-drone list and a late reply stays there, to be taken for the
next command's; when the Tello object exposes that list (``get_own_udp_object()``) it is emptied
before each command, as our client flushes its socket. ``takeoff`` / ``land`` / ``streamon`` /
``streamoff`` / ``emergency`` keep the Tello object's own ``is_flying`` / ``stream_on`` flags
right, so the script's ``tello.end()`` afterwards does what it would have done.

:meth:`DjiTelloPyDrone.close` stops the poller only: the ``Tello`` object stays the script's
(no ``end()``, no ``land``; the strategy lands before it returns). :func:`fly_djitellopy` flies
one landing with a validated parameter file, through the same gate as ``fly --tello``.
"""

from __future__ import annotations

import math
import threading
import time
from pathlib import Path

import numpy as np

from mirrorbench.flight import sdk
from mirrorbench.flight.drone import Frame, Reply, TelloState, clamp_rc, default_timeout_s

#: The text djitellopy 2.5.0 returns (instead of raising) when no reply came in time.
TIMEOUT_PREFIX = "Aborting command"
#: Per-field getters used when the Tello object has no ``get_current_state()``.
GETTERS = {"pitch": "get_pitch", "roll": "get_roll", "yaw": "get_yaw", "vgx": "get_speed_x",
           "vgy": "get_speed_y", "vgz": "get_speed_z", "agx": "get_acceleration_x", "agy": "get_acceleration_y",
           "agz": "get_acceleration_z", "templ": "get_lowest_temperature", "temph": "get_highest_temperature",
           "tof": "get_distance_tof", "h": "get_height", "bat": "get_battery", "baro": "get_barometer",
           "time": "get_flight_time"}


class DjiTelloPyDrone:
    """A djitellopy ``Tello`` (or any object with its methods) as a
    :class:`~mirrorbench.flight.drone.Drone` (see the module docstring).

    ``tello``: the script's ``djitellopy.Tello``. ``camera``: the
    :class:`~mirrorbench.optics.camera.CameraModel` of the stream (default the Tello's 960x720);
    frames of another size are not handed out (counted in ``stats['frames_wrong_size']``).
    ``poll_s``: how often the state and the frame are looked at. Times are ``time.monotonic()``
    seconds from the adapter's creation. ``log`` lists every exchange (``t``, ``event``, ``text``).
    """

    def __init__(self, tello, camera=None, poll_s: float = 0.01):
        self.tello = tello
        self.camera = camera
        self.poll_s = float(poll_s)
        self._t0 = time.monotonic()
        self.speed_mps = 0.5
        self.log: list[dict] = []
        self.stats = {"commands": 0, "replies": 0, "timeouts": 0, "stale_replies_flushed": 0, "rc_sent": 0,
                      "states": 0, "frames": 0, "frames_wrong_size": 0, "first_state_s": None,
                      "first_frame_s": None, "frame_reader_error": None}
        self._cond = threading.Condition()
        self._state = None          # (fields, received_at)
        self._frame = None          # Frame
        self._last_state_obj = None
        self._last_frame_obj = None
        self._reader = None
        self._reader_thread = None
        self._index = -1
        self._handed = -1
        self._stop = threading.Event()
        self._poller = None

    # ------------------------------------------------------------------ helpers
    def _record(self, event: str, text: str, **kw) -> None:
        self.log.append({"t": self.now(), "event": event, "text": text, **kw})

    def _start_poller(self) -> None:
        if self._poller is None:
            self._stop.clear()
            self._poller = threading.Thread(target=self._poll_loop, name="djitellopy-poll", daemon=True)
            self._poller.start()

    def _read_state(self):
        get = getattr(self.tello, "get_current_state", None)
        if get is not None:
            return get()
        fields = {}
        for key, name in GETTERS.items():
            fn = getattr(self.tello, name, None)
            if fn is not None:
                try:
                    fields[key] = fn()
                except Exception:  # noqa: BLE001 - a getter of a field the drone did not send
                    pass
        return fields

    def _poll_loop(self) -> None:
        last_values = None
        while not self._stop.wait(self.poll_s):
            try:
                st = self._read_state()
            except Exception:  # noqa: BLE001 - the Tello object ended: keep the last state, let it age
                st = None
            if st:
                new = st is not self._last_state_obj
                if new and not hasattr(self.tello, "get_current_state"):
                    values = tuple(sorted(st.items()))
                    new, last_values = values != last_values, values
                if new:
                    t = self.now()
                    self._last_state_obj = st
                    with self._cond:
                        self._state = (dict(st), t)
                        self.stats["states"] += 1
                        if self.stats["first_state_s"] is None:
                            self.stats["first_state_s"] = t
                        self._cond.notify_all()
            reader = self._reader
            if reader is None:
                continue
            try:
                img = reader.frame
            except Exception:  # noqa: BLE001
                continue
            if img is None or img is self._last_frame_obj:
                continue
            self._last_frame_obj = img
            img = np.asarray(img)
            if img.ndim != 3 or img.shape[2] != 3:
                continue
            cam = self._camera()
            if (img.shape[1], img.shape[0]) != (cam.width, cam.height):
                self.stats["frames_wrong_size"] += 1
                continue
            t = self.now()
            with self._cond:
                self._index += 1
                self._frame = Frame(image=np.ascontiguousarray(img[..., ::-1]), index=self._index,
                                    t_received_s=t, camera=cam)
                self.stats["frames"] += 1
                if self.stats["first_frame_s"] is None:
                    self.stats["first_frame_s"] = t
                self._cond.notify_all()

    def _camera(self):
        if self.camera is None:
            from mirrorbench.optics.camera import CameraModel

            self.camera = CameraModel.tello()
        return self.camera

    def _open_reader(self) -> None:
        """``get_frame_read()`` blocks until PyAV has probed the stream: done off the control loop."""
        if self._reader is not None or (self._reader_thread is not None and self._reader_thread.is_alive()):
            return

        def run():
            try:
                reader = self.tello.get_frame_read()
                self._last_frame_obj = getattr(reader, "frame", None)  # djitellopy's initial black 300x400
                self._reader = reader
                self._record("video", "frame reader started")
            except Exception as e:  # noqa: BLE001 - no video: the strategy aborts / lands on it
                self.stats["frame_reader_error"] = f"{type(e).__name__}: {e}"
                self._record("video", f"frame reader failed: {type(e).__name__}: {e}")

        self._reader_thread = threading.Thread(target=run, name="djitellopy-frames", daemon=True)
        self._reader_thread.start()

    def _flush_replies(self) -> None:
        own = getattr(self.tello, "get_own_udp_object", None)
        if own is None:
            return
        try:
            responses = own()["responses"]
        except Exception:  # noqa: BLE001 - not djitellopy's layout: nothing to flush
            return
        while responses:
            stale = responses.pop(0)
            self.stats["stale_replies_flushed"] += 1
            text = stale.decode("utf-8", "replace") if isinstance(stale, bytes) else str(stale)
            self._record("stale_reply", text.strip())

    # ------------------------------------------------------------------ Drone protocol
    def connect(self) -> Reply:
        """``tello.connect()`` (SDK mode; djitellopy waits for the first state), then the poller.
        A failure is a Reply, not an exception (``timed_out`` when no reply came)."""
        self._start_poller()
        t0 = self.now()
        try:
            self.tello.connect()
        except Exception as e:  # noqa: BLE001 - djitellopy raises TelloException
            msg = str(e)
            self._record("reply", f"connect failed: {msg}", command="command")
            timed_out = "did not receive" in msg.lower() and "state" not in msg.lower()
            return Reply("command", "" if timed_out else f"error {msg}", self.now() - t0, timed_out=timed_out)
        self._record("reply", "ok", command="command", latency_s=self.now() - t0)
        with self._cond:
            self._cond.wait_for(lambda: self._state is not None, timeout=1.0)
        if getattr(self.tello, "stream_on", False):
            self._open_reader()
        return Reply("command", sdk.OK, self.now() - t0)

    def now(self) -> float:
        return time.monotonic() - self._t0

    def next_frame(self, timeout_s: float = 1.0):
        """The newest frame that appeared since the previous call, or None within ``timeout_s``."""
        with self._cond:
            self._cond.wait_for(lambda: self._frame is not None and self._frame.index > self._handed,
                                timeout=max(0.0, float(timeout_s)))
            f = self._frame
            if f is None or f.index <= self._handed:
                return None
            self._handed = f.index
            return f

    def state(self):
        with self._cond:
            s = self._state
        if s is None:
            return None
        fields, t = s
        return TelloState.from_fields(fields, received_at_s=t).with_age(self.now())

    def rc(self, lr: int, fb: int, ud: int, yaw: int) -> None:
        vals = tuple(clamp_rc(v) for v in (lr, fb, ud, yaw))
        self.tello.send_rc_control(*vals)
        self.stats["rc_sent"] += 1

    def command(self, text: str, timeout_s: float | None = None) -> Reply:
        """Send one SDK command once and wait for its reply (``timeout_s`` None: the command's
        default; rounded up to whole seconds, djitellopy's type checks take ints only). Validated
        first: a command the SDK would reject is not sent."""
        try:
            cmd = sdk.parse_command(text)
        except sdk.CommandError as e:
            self._record("refused", str(text), reply=e.reply, why=e.why)
            return Reply(str(text), e.reply or sdk.ERROR, 0.0)
        if cmd.name == "rc":
            self.rc(*cmd.args)
            return Reply(cmd.text, "", 0.0)
        if cmd.name == "speed":
            self.speed_mps = cmd.args[0] / 100.0
        self.stats["commands"] += 1
        if not cmd.replies:
            self._record("cmd", cmd.text)
            if cmd.name == "emergency" and hasattr(self.tello, "emergency"):
                self.tello.emergency()
            else:
                self.tello.send_command_without_return(cmd.text)
            return Reply(cmd.text, "", 0.0)
        t = default_timeout_s(cmd.text, self.speed_mps) if timeout_s is None else float(timeout_s)
        self._flush_replies()
        t0 = self.now()
        self._record("cmd", cmd.text)
        # djitellopy's @enforce_types takes whole seconds only: round the timeout up
        resp = str(self.tello.send_command_with_return(cmd.text, timeout=max(1, math.ceil(t))))
        lat = self.now() - t0
        if resp.startswith(TIMEOUT_PREFIX):
            self.stats["timeouts"] += 1
            self._record("timeout", cmd.text, latency_s=lat)
            return Reply(cmd.text, "", lat, timed_out=True)
        self.stats["replies"] += 1
        resp = resp.strip()
        self._record("reply", resp, command=cmd.text, latency_s=lat)
        ok = sdk.reply_is_ok(resp)
        if ok:
            self._flags(cmd.name)
        is_value = cmd.spec.kind == "read" and not resp.lower().startswith(("error", "unknown"))
        return Reply(cmd.text, resp, lat, is_value=is_value)

    def _flags(self, name: str) -> None:
        """Keep the Tello object's own flags as its methods would have set them."""
        tello = self.tello
        if name in ("takeoff", "throwfly"):
            tello.is_flying = True
        elif name == "land":
            tello.is_flying = False
        elif name == "streamon":
            tello.stream_on = True
            self._open_reader()
        elif name == "streamoff":
            tello.stream_on = False

    def close(self) -> None:
        """Stop the poller (never sends anything; the Tello object stays the script's)."""
        self._stop.set()
        if self._poller is not None:
            self._poller.join(timeout=2.0)
        self._poller = None

    # conveniences, as on TelloClient ------------------------------------------
    def takeoff(self) -> Reply:
        return self.command("takeoff")

    def land(self) -> Reply:
        return self.command("land")

    def emergency(self) -> Reply:
        return self.command("emergency")


# --------------------------------------------------------------------------- one landing
def fly_djitellopy(tello, params, out=None, scene=None, unvalidated: bool = False, controller: str | None = None,
                   camera=None) -> dict:
    """Fly one autonomous landing with a djitellopy ``Tello`` (or a :class:`DjiTelloPyDrone`).

    ``params``: a ``validated_params.toml`` written by a passing ``mirrorbench landing`` run,
    checked by the same gate as ``fly --tello`` (:func:`~mirrorbench.flight.tello_fly.gate`:
    signature, format, code and rig; ``unvalidated=True`` flies anything readable, with a warning
    and ``validated = false`` in the summary). ``scene``: the rig's scene TOML (default the
    indoor table-1 scene). ``out``: a directory for ``flight.parquet``, ``summary.json``,
    ``sdk.jsonl`` (every exchange of the adapter) and ``flight_xyz.png``. Returns the summary
    (``landed``, ``end_reason``, ``exit_code`` as ``fly --tello``'s, ...). Connects, streams,
    takes off when on the ground, lands; never raises past the strategy (it ends on the ground).
    """
    import json
    import sys

    from mirrorbench.flight.log import FlightLog, landing_summary, plot_flight, write_json, write_parquet
    from mirrorbench.flight.strategy import LandingStrategy
    from mirrorbench.flight.tello_fly import _load_scene, _sha256, _stack, gate

    sc = _load_scene(None if scene is None else str(scene))
    fparams, validated, reasons = gate(params, sc, bool(unvalidated), controller=controller)
    if not validated:
        print("WARNING: flying UNVALIDATED parameters: " + "; ".join(reasons), file=sys.stderr)
    cam, perception, ctrl, footprints, (gxy, gz) = _stack(sc, fparams, controller)
    drone = tello if isinstance(tello, DjiTelloPyDrone) else DjiTelloPyDrone(tello, camera=camera or cam)
    log = FlightLog()
    strategy = LandingStrategy(drone, perception, ctrl, fparams.strategy, log=log, footprints=footprints,
                               truth=None, gain_xy_mps=gxy, gain_z_mps=gz)
    t_wall = time.perf_counter()
    try:
        result = strategy.run()
    finally:
        drone.close()
    df = log.frame(result.t0_sim_s)
    summary = landing_summary(result, df, marker_side_m=sc.marker.side_m)
    summary.update({"validated": validated, "validation_reasons": reasons, "params_path": str(params),
                    "params_sha256": _sha256(params), "client": "djitellopy", "controller": ctrl.name,
                    "wall_s": time.perf_counter() - t_wall, "adapter": dict(drone.stats), "true_state": False})
    if out is not None:
        from mirrorbench.flight.log import SIM_COLUMNS

        out = Path(out)
        out.mkdir(parents=True, exist_ok=True)
        write_parquet(df.drop(columns=[c for c in SIM_COLUMNS if c in df.columns]), out / "flight.parquet")
        write_json(summary, out / "summary.json")
        with open(out / "sdk.jsonl", "w") as fh:
            for row in list(drone.log):
                fh.write(json.dumps(row, default=str) + "\n")
        if result.traceback:
            (out / "traceback.txt").write_text(result.traceback)
        try:
            plot_flight(df, out / "flight_xyz.png", title="djitellopy Tello: "
                        + ("landed" if summary["landed"] else "NOT landed") + f" ({summary['end_reason'] or '?'})")
        except Exception as e:  # noqa: BLE001 - a plot must never hide the log
            print(f"fly_djitellopy: plot not written: {type(e).__name__}: {e}", file=sys.stderr)
    return summary
