"""``mirrorbench tello-sim``: the simulated Tello over the real SDK protocol, in wall-clock time.

Threads (all daemons; :meth:`TelloEmulator.stop` joins them):

- **commands** on ``(host, cmd_port)``: replies go out from this socket, so their source address
  is the drone's (djitellopy matches replies by source IP). ``rc`` gets no reply. The sender of
  ``command`` becomes the client; the state stream to ``client:state_port`` starts at once
  (djitellopy's ``connect()`` waits only 1 s for it).
- **physics** at ``physics_hz`` of wall-clock time: the flight module's Tello dynamics (the same
  model the in-process simulation flies), its SDK motion primitives (replied on completion, as a
  real Tello does), battery, and the drone's own 15 s no-command auto-land.
- **state** at 10 Hz, the SDK string (:func:`~mirrorbench.flight.sdk.format_state`).
- **camera**: renders the newest true pose (Mitsuba at ``scale``, or synthetic frames) and
  upscales it to 960x720; until the first frame is ready the stream carries flat grey frames.
- **video** at ``fps`` while ``streamon``: libx264 Annex-B, SPS/PPS before every IDR, datagrams of
  at most 1460 B to ``client:video_port``.

Faults (:class:`FaultPlan`, ``--fault NAME[:k=v,...]``): ``drop_reply``, ``delay_reply``,
``error_reply``, ``freeze_video``, ``stop_video``, ``drop_video_packets``, ``stop_state``,
``battery``, ``vps_error``, ``occlude_marker``, ``wind``. ``freeze_video`` re-sends one frame (the
image at the freeze, as one self-contained IDR access unit) so every decoded frame is identical;
``stop_video`` sends nothing. Times ``at_s``/``for_s`` count from the
``from`` event (``takeoff``: the takeoff's completion, the default; ``start``; ``command``;
``streamon``). Every activation is logged.

The log (``--log DIR`` -> ``DIR/emulator.parquet``) has one row per event: ``t_wall_s``,
``t_sim_s`` (seconds since launch), ``event`` (cmd, reply, rc, state, video, fault, mode, note),
``text``, ``true_x_m``, ``true_y_m``, ``true_z_m`` (the body in the marker frame), ``mode``, ``bat``.

Networks: the emulator binds ``host`` only and sends only to the address that sent it
``command``. Tests run it on loopback or inside a network namespace they create.
"""

from __future__ import annotations

import dataclasses
import random
import socket
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from mirrorbench.atomic_io import atomic_write
from mirrorbench.errors import ConfigError, InputError
from mirrorbench.flight import sdk
# the scene loader lives with the validated flight code (fly --tello loads its scene through it)
from mirrorbench.flight.params import DEFAULT_SCENE, load_scene_or_default  # noqa: F401
from mirrorbench.markers import marker_model
from mirrorbench.optics import camera_model

#: (assumption) reply to a command sent while a blocking motion runs (as the dynamics' text).
ERR_BUSY = "error Busy"

FAULT_KINDS = {
    "drop_reply": {"cmd": "*", "n": 0, "p": 0.0},
    "delay_reply": {"cmd": "*", "s": 1.0, "n": 0},
    "error_reply": {"cmd": "*", "text": sdk.ERROR, "n": 0},
    "freeze_video": {"at_s": 0.0, "for_s": 1e9, "from": "takeoff"},
    "stop_video": {"at_s": 0.0, "for_s": 1e9, "from": "takeoff"},
    "drop_video_packets": {"p": 0.1},
    "stop_state": {"at_s": 0.0, "for_s": 1e9, "from": "takeoff"},
    "battery": {"start_pct": 87.0, "drain_x": 1.0},
    "vps_error": {"at_s": 0.0, "for_s": 1e9, "from": "takeoff"},
    "occlude_marker": {"at_s": 0.0, "for_s": 1e9, "from": "takeoff"},
    "wind": {"preset": "outdoor_light"},
}
ANCHORS = ("start", "command", "takeoff", "streamon")
#: The state string of a drone at rest on the floor (sent while the drone model loads).
RESTING_STATE = {"pitch": 0, "roll": 0, "yaw": 0, "vgx": 0, "vgy": 0, "vgz": 0, "templ": 60, "temph": 62,
                 "tof": 10, "h": 0, "bat": 87, "baro": 100.0, "time": 0, "agx": 0.0, "agy": 0.0, "agz": -1000.0}
GREY_LEVEL = 128


@dataclass
class Fault:
    """One injected fault: ``kind`` (a key of :data:`FAULT_KINDS`) and its parameters.

    ``n`` (reply faults): act on the first n matching commands (0 = every one); ``p``: act with
    probability p instead. ``cmd``: a command name (``forward``), ``move`` (any of up, down,
    left, right, forward, back, go), or ``*``."""

    kind: str
    params: dict
    spec: str = ""
    hits: int = 0
    active: bool = False

    def matches(self, cmd_name: str) -> bool:
        c = self.params.get("cmd", "*")
        if c in ("*", cmd_name):
            return True
        return c == "move" and cmd_name in sdk.MOVE_DIRECTIONS + ("go",)

    def window(self, anchors: dict, t: float) -> bool:
        a = anchors.get(self.params.get("from", "takeoff"))
        if a is None:
            return False
        t0 = a + float(self.params["at_s"])
        return t0 <= t < t0 + float(self.params["for_s"])


def parse_fault(spec: str, source: str = "--fault") -> Fault:
    """``NAME[:k=v,...]`` -> :class:`Fault`, every key and value checked."""
    name, _, rest = spec.partition(":")
    name = name.strip()
    if name not in FAULT_KINDS:
        raise ConfigError(source, "fault", spec, "one of " + ", ".join(FAULT_KINDS))
    params = dict(FAULT_KINDS[name])
    for item in filter(None, (s.strip() for s in rest.split(",") if rest)):
        k, eq, v = item.partition("=")
        k = k.strip()
        if not eq or k not in params:
            raise ConfigError(source, f"{name}.{k}", item, "k=v with k one of " + ", ".join(params))
        params[k] = _typed(v.strip(), params[k], source, f"{name}.{k}")
    return _checked(Fault(name, params, spec), source)


def _typed(v, default, source, field_):
    try:
        if isinstance(default, bool):
            return str(v).lower() in ("1", "true", "yes")
        if isinstance(default, int):
            return int(v)
        if isinstance(default, float):
            return float(v)
    except (TypeError, ValueError):
        raise ConfigError(source, field_, v, f"a {type(default).__name__}") from None
    return str(v)


def _checked(f: Fault, source: str) -> Fault:
    p = f.params
    if "p" in p and not 0.0 <= p["p"] <= 1.0:
        raise ConfigError(source, f"{f.kind}.p", p["p"], "a probability in [0, 1]")
    if "n" in p and p["n"] < 0:
        raise ConfigError(source, f"{f.kind}.n", p["n"], "an integer >= 0")
    for k in ("at_s", "for_s", "s", "drain_x"):
        if k in p and p[k] < 0:
            raise ConfigError(source, f"{f.kind}.{k}", p[k], ">= 0")
    if "from" in p and p["from"] not in ANCHORS:
        raise ConfigError(source, f"{f.kind}.from", p["from"], "one of " + ", ".join(ANCHORS))
    if "cmd" in p and p["cmd"] not in ("*", "move") and p["cmd"] not in sdk.COMMANDS:
        raise ConfigError(source, f"{f.kind}.cmd", p["cmd"], "an SDK command name, 'move' or '*'")
    if f.kind == "battery" and not 0 <= p["start_pct"] <= 100:
        raise ConfigError(source, "battery.start_pct", p["start_pct"], "in [0, 100]")
    return f


@dataclass
class FaultPlan:
    """The faults of one emulator (or simulated) session, with their activation bookkeeping."""

    faults: list[Fault] = field(default_factory=list)
    seed: int = 0

    def __post_init__(self):
        self._rng = random.Random(self.seed)
        self._lock = threading.Lock()

    @classmethod
    def parse(cls, specs=(), seed: int = 0) -> "FaultPlan":
        return cls([parse_fault(s) for s in specs], seed)

    @classmethod
    def from_toml(cls, path, seed: int = 0) -> "FaultPlan":
        """A TOML file of ``[[fault]]`` tables: ``kind = "drop_reply"`` plus its parameters."""
        import tomllib

        try:
            data = tomllib.loads(Path(path).read_text())
        except FileNotFoundError:
            raise ConfigError(str(path), "(file)", None, "a TOML file of [[fault]] tables") from None
        except tomllib.TOMLDecodeError as e:
            raise ConfigError(str(path), "(syntax)", str(e), "valid TOML") from None
        out = []
        for i, t in enumerate(data.get("fault", [])):
            t = dict(t)
            kind = t.pop("kind", None)
            spec = f"{kind}:" + ",".join(f"{k}={v}" for k, v in t.items())
            out.append(parse_fault(spec, f"{path} [[fault]] #{i + 1}"))
        return cls(out, seed)

    def of(self, kind: str) -> list[Fault]:
        return [f for f in self.faults if f.kind == kind]

    def _take(self, f: Fault) -> bool:
        p = f.params
        if p.get("p", 0.0) > 0.0:
            hit = self._rng.random() < p["p"]
        else:
            hit = p.get("n", 0) == 0 or f.hits < p["n"]
        if hit:
            f.hits += 1
        return hit

    def reply_action(self, cmd_name: str):
        """What happens to the reply of ``cmd_name``: ``("error", text)`` (not executed),
        ``("drop", None)``, ``("delay", s)`` or None; the first matching fault wins."""
        with self._lock:
            for f in self.faults:
                if f.kind in ("drop_reply", "delay_reply", "error_reply") and f.matches(cmd_name):
                    if self._take(f):
                        if f.kind == "error_reply":
                            return "error", f.params["text"], f
                        if f.kind == "drop_reply":
                            return "drop", None, f
                        return "delay", float(f.params["s"]), f
        return None

    def in_window(self, kind: str, anchors: dict, t: float) -> Fault | None:
        for f in self.of(kind):
            if f.window(anchors, t):
                return f
        return None

    def drop_packet(self) -> bool:
        with self._lock:
            return any(self._rng.random() < f.params["p"] for f in self.of("drop_video_packets"))


# --------------------------------------------------------------------------- cameras
class _Camera:
    """Frames of the emulator's camera: ``capture(T_world_body, occluded) -> uint8 RGB (720, 960, 3)``."""

    width, height = sdk.STREAM_WIDTH, sdk.STREAM_HEIGHT

    def _upscale(self, rgb: np.ndarray) -> np.ndarray:
        import cv2

        if rgb.shape[:2] == (self.height, self.width):
            return np.ascontiguousarray(rgb)
        return cv2.resize(rgb, (self.width, self.height), interpolation=cv2.INTER_LINEAR)

    def close(self) -> None:
        pass


class SyntheticCamera(_Camera):
    """No Mitsuba: the marker pasted where the exact ground truth puts it in each view
    (:func:`~mirrorbench.dataset.groundtruth.frame_ground_truth` +
    :func:`~mirrorbench.detect.synthetic.paste_marker`), on a textured grey background, at
    ``scale`` and upscaled. For fast tests of the network path."""

    def __init__(self, scene, scale: float = 1 / 3, seed: int = 0):
        from mirrorbench.detect.synthetic import background

        self.scene = scene
        self.camera = camera_model(scene).scaled(scale)
        self.marker = marker_model(scene)
        self._bg = background(self.camera.width, self.camera.height, seed=seed)

    def capture(self, T_world_body: np.ndarray, occluded: bool = False) -> np.ndarray:
        from mirrorbench.dataset.groundtruth import frame_ground_truth
        from mirrorbench.detect.synthetic import paste_marker

        img = self._bg
        if not occluded:
            for rec in frame_ground_truth(self.scene, T_world_body, camera=self.camera):
                if rec["marker"] == "outer" and rec["in_view"]:
                    img = paste_marker(img, rec["corners_px"], self.marker, supersample=2)
        return self._upscale(np.repeat(img[..., None], 3, axis=2))


class RenderedCamera(_Camera):
    """Mitsuba at ``scale`` and ``spp`` through the scene's sensor/ISP model (sensor switched on,
    as a real Tello always has it; no second codec: the stream itself is the H.264 link). An
    occluding board (a grey textured plane) is declared when the Renderer is built and parked
    below the floor until an ``occlude_marker`` fault puts it 5 cm over the marker."""

    def __init__(self, scene, scale: float = 1 / 3, spp: int = 8, seed: int = 0):
        from mirrorbench.render.renderer import Renderer
        from mirrorbench.config.sensor import VideoConfig
        from mirrorbench.sensor.pipeline import FramePipeline
        from mirrorbench.transforms import make_T

        scene = scene.with_overrides({"camera.scale": float(scale), "sensor.enabled": True})
        side = 2.0 * scene.marker.side_m
        board = np.full((8, 8, 3), 90, np.uint8)
        self._T_park = make_T(np.eye(3), [0.0, 0.0, -50.0])
        T_m = scene.T_world_marker()
        self._T_cover = T_m @ make_T(np.eye(3), [0.0, 0.0, 0.05])
        self.renderer = Renderer(scene, textured_planes=[{"name": "occluder", "image": board,
                                                          "size_m": (side, side),
                                                          "T_world_plane": self._T_park}])
        self.camera = self.renderer.camera
        self.pipeline = FramePipeline(scene.sensor, VideoConfig(codec="none"), camera=self.camera, seed=seed)
        self.spp, self.seed, self._i = int(spp), int(seed), 0

    def capture(self, T_world_body: np.ndarray, occluded: bool = False) -> np.ndarray:
        T = self._T_cover if occluded else self._T_park
        lin = self.renderer.render(T_world_body, spp=self.spp, seed=self.seed * 1_000_003 + self._i,
                                   plane_poses={"occluder": T})
        rgb = self.pipeline(lin, self._i)
        self._i += 1
        return self._upscale(rgb)

    def close(self) -> None:
        self.pipeline.close()
        self.renderer.close()


# --------------------------------------------------------------------------- emulator
@dataclass
class EmulatorConfig:
    """Network and stream settings of one emulator (the CLI's options)."""

    host: str = "127.0.0.1"
    cmd_port: int = sdk.CMD_PORT
    state_port: int = sdk.STATE_PORT
    video_port: int = sdk.VIDEO_PORT
    frames: str = "render"          # render | synthetic
    scale: float = 1 / 3
    spp: int = 8
    fps: int = 30
    bitrate_bps: int = 3_000_000
    physics_hz: float = 200.0
    battery_pct: float = 87.0
    seed: int = 0
    quiet: bool = False
    #: start hovering at the scene's rig pose (lens at rig.height_m) instead of landed below it
    start_airborne: bool = False


class TelloEmulator:
    """The emulator.

    ``vehicle``: a :class:`DynamicsVehicle` (the flight dynamics in wall-clock time) and
    ``scene`` its scene; or both None and ``loader() -> (scene, vehicle)``, run in a thread after
    the command socket is up, so ``command`` is answered (and a resting state string streamed)
    before the heavy imports finish. ``camera``: a camera object, or None to build one from
    ``config.frames`` in the camera thread (grey frames until it is ready)."""

    def __init__(self, config: EmulatorConfig, vehicle=None, scene=None, faults: FaultPlan | None = None,
                 log_dir=None, camera=None, loader=None):
        if (vehicle is None or scene is None) and loader is None:
            raise InputError("TelloEmulator needs a vehicle and a scene, or a loader")
        self.cfg = config
        self.vehicle = vehicle
        self.scene = scene
        self._loader = loader
        self.ready = threading.Event()
        if vehicle is not None and scene is not None:
            self.ready.set()
        self.load_error: str | None = None
        self.faults = faults or FaultPlan()
        self.log_dir = Path(log_dir) if log_dir else None
        self._camera = camera
        self.t0 = time.monotonic()
        self.anchors: dict[str, float] = {"start": 0.0}
        self.client_ip: str | None = None
        self.streaming = False
        self.state_port, self.video_port = config.state_port, config.video_port
        self._lock = threading.RLock()
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self._rows: list[dict] = []
        self._pending: list[tuple[float, str, str, object]] = []   # (due_t, reply, cmd, fault)
        self._busy_cmd: sdk.Command | None = None
        self._latest_rgb: np.ndarray | None = None
        self._latest_serial = 0
        self.camera_ready_s: float | None = None
        self.camera_error: str | None = None
        self.render_fps = 0.0
        self.stats = {"commands": 0, "replies": 0, "rc": 0, "state_sent": 0, "video_frames": 0,
                      "video_datagrams": 0, "video_dropped": 0, "max_datagram": 0}
        self._marker_inv = None
        self._client_port = config.cmd_port
        self._busy_action = None
        self._stream_restart = False
        self.sock = None

    # ------------------------------------------------------------------ helpers
    def now(self) -> float:
        return time.monotonic() - self.t0

    def _say(self, msg: str) -> None:
        if not self.cfg.quiet:
            print(f"tello-sim: {msg}", file=sys.stderr, flush=True)

    def _true_xyz(self) -> tuple[float, float, float]:
        from mirrorbench.transforms import inv_T

        if not self.ready.is_set():
            return float("nan"), float("nan"), float("nan")
        if self._marker_inv is None:
            self._marker_inv = inv_T(self.scene.T_world_marker())
        T = self._marker_inv @ self.vehicle.T_world_body()
        return float(T[0, 3]), float(T[1, 3]), float(T[2, 3])

    def log(self, event: str, text: str = "") -> None:
        with self._lock:
            x, y, z = self._true_xyz()
            self._rows.append({"t_wall_s": time.time(), "t_sim_s": self.now(), "event": event,
                               "text": str(text), "true_x_m": x, "true_y_m": y, "true_z_m": z,
                               "mode": str(self.vehicle.mode) if self.ready.is_set() else "booting",
                               "bat": float(self.vehicle.battery_pct) if self.ready.is_set() else float(self.cfg.battery_pct)})

    def _fault_note(self, f: Fault, what: str) -> None:
        self.log("fault", f"{f.kind} {what} ({f.spec or f.kind})")

    # ------------------------------------------------------------------ lifecycle
    def start(self) -> "TelloEmulator":
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            s.bind((self.cfg.host, self.cfg.cmd_port))
        except OSError as e:
            s.close()
            raise InputError(f"cannot bind {self.cfg.host}:{self.cfg.cmd_port}: {e} "
                             "(an address of this host or of a network namespace it runs in)") from e
        s.settimeout(0.1)
        self.sock = s
        self._out = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)  # state + video, from host
        self._out.bind((self.cfg.host, 0))
        self._out.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 4 << 20)
        self.log("note", f"listening on {self.cfg.host}:{self.cfg.cmd_port}")
        self._say(f"listening on {self.cfg.host}:{self.cfg.cmd_port} "
                  f"(state -> client:{self.state_port}, video -> client:{self.video_port})")
        for fn, name in ((self._command_loop, "cmd"), (self._load, "load"), (self._physics_loop, "physics"),
                         (self._state_loop, "state"), (self._camera_loop, "camera"),
                         (self._video_loop, "video")):
            t = threading.Thread(target=fn, name=f"tello-sim-{name}", daemon=True)
            t.start()
            self._threads.append(t)
        return self

    def _load(self) -> None:
        if self.ready.is_set():
            return
        try:
            t0 = time.monotonic()
            self.scene, self.vehicle = self._loader()
            self.ready.set()
            self.log("note", f"drone model ready ({time.monotonic() - t0:.1f} s)")
        except Exception as e:  # noqa: BLE001 - say why, keep answering 'command'
            self.load_error = f"{type(e).__name__}: {e}"
            self._say(f"cannot build the simulated drone: {self.load_error}")
            self.log("note", f"load failed: {self.load_error}")

    def wait_ready(self, timeout_s: float = 30.0) -> bool:
        """Block until the drone model is built (True) or ``timeout_s`` passes / loading failed."""
        end = time.monotonic() + timeout_s
        while not self.ready.wait(0.05):
            if self.load_error is not None or time.monotonic() > end or self._stop.is_set():
                return False
        return True

    def serve_forever(self) -> None:
        """Block until :meth:`stop` (or SIGINT/SIGTERM in the CLI)."""
        while not self._stop.wait(0.2):
            pass

    def stop(self) -> None:
        """Stop every thread, close the sockets and write the log."""
        if self._stop.is_set():
            return
        self._stop.set()
        for t in self._threads:
            t.join(timeout=5.0)
        for s in (self.sock, getattr(self, "_out", None)):
            if s is not None:
                s.close()
        if self._camera is not None:
            self._camera.close()
        self.log("note", "stopped")
        self.write_log()

    def write_log(self) -> Path | None:
        if self.log_dir is None:
            return None
        import pandas as pd

        self.log_dir.mkdir(parents=True, exist_ok=True)
        path = self.log_dir / "emulator.parquet"
        rows = pd.DataFrame(list(self._rows))
        atomic_write(path, lambda p: rows.to_parquet(p, index=False))
        return path

    def __enter__(self):
        return self.start()

    def __exit__(self, *exc):
        self.stop()

    # ------------------------------------------------------------------ replies
    def _reply(self, text: str, cmd: str = "") -> None:
        """Send ``text`` to the client's command port (the sender of the last command)."""
        if self.client_ip is None:
            return
        try:
            self.sock.sendto(text.encode("utf-8"), (self.client_ip, self._client_port))
        except OSError as e:
            self.log("note", f"reply to {cmd!r} not sent: {e}")
            return
        self.stats["replies"] += 1
        self.log("reply", f"{cmd} -> {text}")

    def _finish(self, cmd: sdk.Command, text: str, action) -> None:
        """The reply of an executed command, through its reply fault (drop/delay)."""
        if action is not None and action[0] == "drop":
            self._fault_note(action[2], f"dropped the reply {text!r} to {cmd.text!r}")
            return
        if action is not None and action[0] == "delay":
            self._fault_note(action[2], f"delays the reply {text!r} to {cmd.text!r} by {action[1]} s")
            with self._lock:
                self._pending.append((self.now() + action[1], text, cmd.text, None))
            return
        self._reply(text, cmd.text)

    # ------------------------------------------------------------------ threads
    def _command_loop(self) -> None:
        while not self._stop.is_set():
            try:
                data, addr = self.sock.recvfrom(2048)
            except (TimeoutError, socket.timeout):
                continue
            except OSError:
                return
            try:
                self._handle(data, addr)
            except Exception as e:  # noqa: BLE001 - the emulator must keep serving
                self.log("note", f"internal error on {data!r}: {type(e).__name__}: {e}")
                self._say(f"internal error on {data!r}: {type(e).__name__}: {e}")

    def _handle(self, data: bytes, addr) -> None:
        text = data.decode("utf-8", "replace").strip()
        if not self.ready.is_set():
            if text == "command":  # SDK mode needs no drone model yet
                if self.client_ip != addr[0]:
                    self._say(f"client {addr[0]} (replies to port {addr[1]})")
                self.client_ip, self._client_port = addr[0], addr[1]
                self.stats["commands"] += 1
                self.anchors.setdefault("command", self.now())
                self.log("cmd", text)
                self._reply(sdk.OK, text)
                return
            if not self.wait_ready(10.0):
                if addr[0] == self.client_ip and not text.startswith("rc"):
                    self._client_port = addr[1]
                    self._reply(sdk.ERROR, text)
                return
        t = self.now()
        with self._lock:
            try:
                cmd = sdk.parse_command(data)
            except sdk.CommandError as e:
                if self.client_ip is None and text != "command":
                    return
                self.log("cmd", text)
                self.vehicle.note_command(t)
                if e.reply is not None:
                    self._client_port = addr[1]
                    self._reply(e.reply, text)
                return
            if cmd.name == "command":
                if self.client_ip != addr[0]:
                    self._say(f"client {addr[0]} (replies to port {addr[1]})")
                self.client_ip = addr[0]
                self.anchors.setdefault("command", t)
            if self.client_ip is None or addr[0] != self.client_ip:
                return  # not in SDK mode yet / someone else: the Tello ignores it
            self._client_port = addr[1]
            self.vehicle.note_command(t)
            if cmd.name == "rc":
                self.stats["rc"] += 1
                self.log("rc", cmd.text)
                if self._busy_cmd is None:
                    self.vehicle.set_rc(*cmd.args)
                return
            self.stats["commands"] += 1
            self.log("cmd", cmd.text)
            action = self.faults.reply_action(cmd.name)
            if action is not None and action[0] == "error":
                self._fault_note(action[2], f"answers {cmd.text!r} with {action[1]!r}")
                self._reply(action[1], cmd.text)
                return
            reply = self._execute(cmd, t)
            if reply is not None:
                self._finish(cmd, reply, action)
            elif self._busy_cmd is cmd:
                self._busy_action = action  # replied by the physics thread on completion

    def _execute(self, cmd: sdk.Command, t: float) -> str | None:
        """Run one parsed command; returns its reply, or None when a motion primitive started
        (its reply comes on completion) or the command gets no reply (``emergency``)."""
        v = self.vehicle
        n = cmd.name
        if n in ("stop", "emergency") and self._busy_cmd is not None:
            self.log("note", f"{n} aborts {self._busy_cmd.text!r}")
            self._busy_cmd = None
        if self._busy_cmd is not None and n not in ("stop", "emergency"):
            return ERR_BUSY  # (assumption) a blocking motion is running
        if n in ("command", "keepalive", "mon", "moff", "mdirection", "setfps", "setbitrate",
                 "setresolution", "downvision", "wifi", "ap"):
            return sdk.OK
        if n == "streamon":
            if not self.streaming:
                self.streaming = True
                self.anchors["streamon"] = t
                self._stream_restart = True
            return sdk.OK
        if n == "streamoff":
            self.streaming = False
            return sdk.OK
        if n == "port":
            self.state_port, self.video_port = cmd.args
            self.log("note", f"ports: state {self.state_port}, video {self.video_port}")
            return sdk.OK
        if cmd.spec.kind == "read":
            return sdk.format_read_reply(n, v.sdk_fields(t), {"speed_cmps": v.speed_mps * 100.0})
        if cmd.is_motion and n not in ("takeoff", "land"):
            f = self.faults.in_window("vps_error", self.anchors, t)
            if f is not None:
                self._fault_note(f, f"answers {cmd.text!r} with {sdk.ERROR_NO_VALID_IMU!r}")
                return sdk.ERROR_NO_VALID_IMU
        if n == "reboot":
            return None
        reply, blocking = v.command(cmd, t)
        if blocking:
            self._busy_cmd = cmd
            return None
        return reply

    def _physics_loop(self) -> None:
        if not self.wait_ready(120.0):
            return
        dt_nom = 1.0 / self.cfg.physics_hz
        mode = None
        while not self._stop.is_set():
            time.sleep(dt_nom)
            t = self.now()
            with self._lock:
                done = self.vehicle.step(t)
                for text in self.vehicle.pop_events():
                    self.log("note", text)
                    self._say(text)
                if done is not None and self._busy_cmd is not None:
                    cmd, action = self._busy_cmd, self._busy_action
                    self._busy_cmd = None
                    if cmd.name == "takeoff" and sdk.reply_is_ok(done):
                        self.anchors["takeoff"] = t
                    self._finish(cmd, done, action)
                if self.vehicle.mode != mode:
                    mode = self.vehicle.mode
                    self.log("mode", mode)
                due = [p for p in self._pending if p[0] <= t]
                self._pending = [p for p in self._pending if p[0] > t]
                for _, text, cmdtext, _ in due:
                    self._reply(text, cmdtext)
                self._check_fault_windows(t)

    def _check_fault_windows(self, t: float) -> None:
        for i, f in enumerate(self.faults.faults):
            if "at_s" not in f.params:
                continue
            on = f.window(self.anchors, t)
            if on != f.active:
                f.active = on
                self._fault_note(f, "starts" if on else "ends")

    def _ticks(self, period: float):
        """Yield every ``period`` s of wall-clock time until stopped (a late tick restarts the
        schedule from now instead of bursting to catch up)."""
        nxt = time.monotonic()
        while not self._stop.is_set():
            nxt += period
            delay = nxt - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            else:
                nxt = time.monotonic()
            yield

    def _state_loop(self) -> None:
        for _ in self._ticks(1.0 / sdk.STATE_RATE_HZ):
            t = self.now()
            if self.client_ip is None:
                continue
            if self.faults.in_window("stop_state", self.anchors, t):
                continue
            if self.ready.is_set():
                with self._lock:
                    text = sdk.format_state(self.vehicle.sdk_fields(t))
            else:  # resting on the floor while the model loads
                text = sdk.format_state(dict(RESTING_STATE, bat=self.cfg.battery_pct))
            try:
                self._out.sendto(text.encode("ascii"), (self.client_ip, self.state_port))
                self.stats["state_sent"] += 1
            except OSError:
                continue
            self.log("state", text.strip())

    def _make_camera(self):
        if self._camera is not None:
            return self._camera
        cfg = self.cfg
        if cfg.frames == "synthetic":
            self._camera = SyntheticCamera(self.scene, cfg.scale, cfg.seed)
        else:
            self._camera = RenderedCamera(self.scene, cfg.scale, cfg.spp, cfg.seed)
        return self._camera

    def _camera_loop(self) -> None:
        if not self.wait_ready(120.0):
            return
        try:
            cam = self._make_camera()
        except Exception as e:  # noqa: BLE001 - keep serving commands, stream grey
            self.camera_error = f"{type(e).__name__}: {e}"
            self.log("note", f"camera failed: {self.camera_error}")
            self._say(f"camera failed ({self.camera_error}); streaming grey frames")
            return
        n, t_start = 0, None
        period = 1.0 / max(1, self.cfg.fps)
        while not self._stop.is_set():
            t = self.now()
            with self._lock:
                T = self.vehicle.T_world_body().copy()
            occ = self.faults.in_window("occlude_marker", self.anchors, t) is not None
            t0 = time.monotonic()
            try:
                rgb = cam.capture(T, occluded=occ)
            except Exception as e:  # noqa: BLE001
                self.camera_error = f"{type(e).__name__}: {e}"
                self.log("note", f"camera failed: {self.camera_error}")
                return
            el = time.monotonic() - t0
            with self._lock:
                self._latest_rgb = rgb
                self._latest_serial += 1
            n += 1
            if self.camera_ready_s is None:
                self.camera_ready_s = self.now()
                t_start = time.monotonic()
                self.log("note", f"camera ready (first frame {self.camera_ready_s:.1f} s after launch)")
                self._say(f"camera ready (first frame {self.camera_ready_s:.1f} s after launch)")
            elif n > 1:
                self.render_fps = (n - 1) / max(1e-9, time.monotonic() - t_start)
            if el < period:
                time.sleep(period - el)

    def _video_loop(self) -> None:
        grey = np.full((sdk.STREAM_HEIGHT, sdk.STREAM_WIDTH, 3), GREY_LEVEL, np.uint8)
        enc, frozen = None, None
        for _ in self._ticks(1.0 / self.cfg.fps):
            if not self.streaming or self.client_ip is None:
                enc = None
                continue
            t = self.now()
            if self._stream_restart or enc is None:
                self._stream_restart = False
                enc = sdk.AnnexBEncoder(sdk.STREAM_WIDTH, sdk.STREAM_HEIGHT, self.cfg.fps,
                                        self.cfg.bitrate_bps)
            if self.faults.in_window("stop_video", self.anchors, t):
                continue
            with self._lock:
                rgb = self._latest_rgb if self._latest_rgb is not None else grey
            if self.faults.in_window("freeze_video", self.anchors, t):
                if frozen is None:  # the frame at the freeze, as a self-contained IDR access unit
                    frozen = sdk.packetize(sdk.AnnexBEncoder(sdk.STREAM_WIDTH, sdk.STREAM_HEIGHT, self.cfg.fps,
                                                             self.cfg.bitrate_bps).encode(rgb))
                dgs = frozen
            else:
                if frozen is not None:  # resume with an IDR: the decoder last saw the frozen one
                    frozen = None
                    enc = sdk.AnnexBEncoder(sdk.STREAM_WIDTH, sdk.STREAM_HEIGHT, self.cfg.fps, self.cfg.bitrate_bps)
                dgs = sdk.packetize(enc.encode(rgb))
            sent = 0
            for d in dgs:
                if self.faults.drop_packet():
                    self.stats["video_dropped"] += 1
                    continue
                try:
                    self._out.sendto(d, (self.client_ip, self.video_port))
                    sent += 1
                except OSError:
                    break
                self.stats["max_datagram"] = max(self.stats["max_datagram"], len(d))
            self.stats["video_frames"] += 1
            self.stats["video_datagrams"] += sent


# --------------------------------------------------------------------------- construction


# --------------------------------------------------------------------------- the vehicle
class DynamicsVehicle:
    """The flight module's :class:`~mirrorbench.flight.dynamics.TelloDynamics` driven in
    wall-clock time (``step(t)`` integrates up to emulator time ``t``), plus what the state
    string reports: attitude as the Tello's IMU prints it (integer degrees with noise and yaw drift,
    :class:`~mirrorbench.calib.imu.TelloImuModel`), ``h`` above the take-off point and ``tof`` above
    the floor (cm), ``vg*`` in the nav frame (dm/s; x forward at power-on, y right, z down),
    ``ag*`` the body-frame specific force (0.001 g; ``agz`` about -1000 at rest)."""

    def __init__(self, dyn, T_world_nav_level: np.ndarray, imu=None, seed: int = 0):
        from mirrorbench.calib.imu import TelloImuModel

        self.dyn = dyn
        self.imu = imu or TelloImuModel()
        self._R_nav_world = np.asarray(T_world_nav_level, float)[:3, :3].T
        self._rng = np.random.default_rng([int(seed), 0x1B])
        self._att = (0, 0, 0)
        self._att_t = -np.inf
        self._ev = 0

    # what the emulator reads
    @property
    def mode(self) -> str:
        return self.dyn.mode

    @property
    def battery_pct(self) -> float:
        return self.dyn.battery_pct

    @property
    def speed_mps(self) -> float:
        return self.dyn.speed_setting_mps

    def T_world_body(self) -> np.ndarray:
        return self.dyn.T_world_body()

    # what the emulator drives
    def note_command(self, t: float) -> None:
        self.step(t)
        self.dyn.last_cmd_t = self.dyn.t

    def set_rc(self, lr, fb, ud, yaw) -> None:
        self.dyn.set_rc(lr, fb, ud, yaw)

    def command(self, cmd: sdk.Command, t: float):
        """``(reply, blocking)`` of a motion/setting command (see ``TelloDynamics.command``)."""
        self.step(t)
        return self.dyn.command(cmd.text)

    def step(self, t: float) -> str | None:
        """Integrate to ``t``; the reply of a blocking command that finished, if any."""
        if t > self.dyn.t:
            self.dyn.step_to(t)
        return self.dyn.pop_reply(t)

    def pop_events(self) -> list[str]:
        ev = self.dyn.events[self._ev:]
        self._ev = len(self.dyn.events)
        return [text for _, text in ev]

    def sdk_fields(self, t: float) -> dict:
        from mirrorbench.calib.imu import R_to_euler

        d = self.dyn
        if t - self._att_t >= 1.0 / self.imu.rate_hz - 1e-9 or not np.isfinite(self._att_t):
            e = np.array(R_to_euler(self._R_nav_world @ d.R_world_body()), float)  # roll, pitch, yaw
            e = e + np.asarray(self.imu.bias_deg, float)
            e[2] += self.imu.yaw_drift_deg_per_min * t / 60.0
            e = e + self._rng.normal(0.0, self.imu.noise_deg, 3)
            e[2] = (e[2] + 180.0) % 360.0 - 180.0
            self._att, self._att_t = tuple(int(round(x)) for x in e), t
        roll, pitch, yaw = self._att
        v_nav = self._R_nav_world @ d.v
        f = d.specific_force_body() / 9.80665 * 1000.0
        z = float(d.p[2])
        return {"pitch": pitch, "roll": roll, "yaw": yaw,
                "vgx": 10.0 * v_nav[0], "vgy": 10.0 * v_nav[1], "vgz": 10.0 * v_nav[2],
                "templ": 60 + int(d.motor_time_s // 120), "temph": 62 + int(d.motor_time_s // 120),
                "tof": max(10.0, 100.0 * z), "h": 100.0 * (z - d.z_takeoff) if d.airborne else 0,
                "bat": int(d.battery_pct), "baro": 100.0 + z, "time": int(d.motor_time_s),
                "agx": f[0], "agy": f[1], "agz": f[2]}


def default_auto_land_s() -> float:
    """The no-command auto-land delay the emulator's dynamics use by default (s)."""
    from mirrorbench.flight.dynamics import TelloDynamicsParams

    return float(TelloDynamicsParams().auto_land_no_cmd_s)


def build_vehicle(scene, config: EmulatorConfig, faults: FaultPlan | None = None, dynamics=None):
    """The emulator's drone: landed at the scene's rig pose (x, y, heading; or hovering at it with
    ``config.start_airborne``), the flight module's
    dynamics with ``dynamics`` overrides ({field: value} or TelloDynamicsParams), the battery
    from ``config`` or a ``battery`` fault (``drain_x`` shortens ``battery_flight_s``), and the
    wind of a ``wind`` fault."""
    from mirrorbench.config.schema import build
    from mirrorbench.flight.dynamics import TelloDynamics, TelloDynamicsParams
    from mirrorbench.flight.wind import WindConfig, WindModel

    faults = faults or FaultPlan()
    if isinstance(dynamics, TelloDynamicsParams):
        params = dynamics
    else:
        params = build(TelloDynamicsParams, dict(dynamics or {}), "emulator dynamics")
    battery = float(config.battery_pct)
    for f in faults.of("battery"):
        battery = float(f.params["start_pct"])
        params = dataclasses.replace(params, battery_flight_s=params.battery_flight_s / max(f.params["drain_x"], 1e-6))
    params = dataclasses.replace(params, battery_start_pct=battery)
    wind = None
    for f in faults.of("wind"):
        wind = WindModel(WindConfig(preset=str(f.params["preset"])), seed=config.seed)
    T0 = scene.T_world_body()
    yaw0 = float(np.arctan2(T0[1, 0], T0[0, 0]))
    dyn = TelloDynamics(params, p0=T0[:3, 3], yaw0_rad=yaw0, airborne=bool(config.start_airborne), wind=wind,
                        seed=config.seed)
    from mirrorbench.transforms import make_T, rot_z

    T_world_nav = make_T(rot_z(yaw0) @ np.diag([1.0, -1.0, -1.0]), np.zeros(3))
    return DynamicsVehicle(dyn, T_world_nav, seed=config.seed)
