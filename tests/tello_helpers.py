"""Shared helpers of the Tello tests: free loopback ports, an emulator on loopback, a raw SDK
socket (independent of our client), and the emulator's event log."""

from __future__ import annotations

import contextlib
import socket
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
LOOPBACK = "127.0.0.1"


#: Quicker takeoff/landing for protocol tests (what they check does not depend on the climb time;
#: the default dynamics fly the acceptance and client tests).
FAST = {"takeoff_spool_s": 0.1, "takeoff_settle_s": 0.2, "takeoff_speed_mps": 1.0,
        "land_speed_mps": 1.0, "motor_stop_s": 0.2}


#: What `mirrorbench landing` validates: per controller, its metrics and whether it passed.
METRICS = {c: {"n": 10, "success_rate": 1.0, "passed": True} for c in ("paper", "cascade")}


def write_params(path, overrides=None, passed=True, scene=None, metrics=None):
    """A validated parameter file as `mirrorbench landing` writes it (its own writer)."""
    from mirrorbench.flight.params import FlightParams, write_validated_params

    params = FlightParams()
    if overrides:
        params = params.with_overrides(overrides)
    exp = path.parent / "landing.toml"
    exp.write_text("name = 'test'\n")
    if scene is None:
        from mirrorbench.flight.emulator import load_scene_or_default

        scene = load_scene_or_default(str(ROOT / "scenes" / "table1_indoor.toml"))
    write_validated_params(path, params, experiment_path=exp, scene=scene, passed=passed,
                           criteria={"success_rate_min": 0.9}, metrics=METRICS if metrics is None else metrics)
    return path


def free_udp_ports(n: int) -> list[int]:
    socks, ports = [], []
    for _ in range(n):
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.bind((LOOPBACK, 0))
        socks.append(s)
        ports.append(s.getsockname()[1])
    for s in socks:
        s.close()
    return ports


def scene():
    from mirrorbench.flight.emulator import load_scene_or_default

    return load_scene_or_default(str(ROOT / "scenes" / "table1_indoor.toml"))


@contextlib.contextmanager
def emulator(tmp_path, faults=(), frames="synthetic", fps=10, scale=0.25, battery=87.0,
             dynamics=None, overrides=None, fault_seed=0, **cfg_kw):
    """A started emulator on loopback with fresh ports; yields it (``.cfg`` has the ports).
    Stopped (and its log written to ``tmp_path/emu``) on exit."""
    from mirrorbench.flight.emulator import EmulatorConfig, FaultPlan, TelloEmulator, build_vehicle, load_scene_or_default

    cp, sp, vp = free_udp_ports(3)
    sc = load_scene_or_default(str(ROOT / "scenes" / "table1_indoor.toml"), overrides or {})
    cfg = EmulatorConfig(host=LOOPBACK, cmd_port=cp, state_port=sp, video_port=vp, frames=frames,
                         fps=fps, scale=scale, battery_pct=battery, quiet=True, **cfg_kw)
    plan = FaultPlan.parse(list(faults), seed=fault_seed)
    emu = TelloEmulator(cfg, build_vehicle(scene=sc, config=cfg, faults=plan, dynamics=dynamics), sc, plan,
                        log_dir=tmp_path / "emu")
    emu.start()
    try:
        yield emu
    finally:
        emu.stop()


class RawSdk:
    """A bare UDP SDK peer (stdlib only, independent of our client): sends commands from an
    ephemeral port and reads replies; listens for state on the emulator's state port."""

    def __init__(self, emu):
        self.addr = (LOOPBACK, emu.cfg.cmd_port)
        self.cmd = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.cmd.bind((LOOPBACK, 0))
        self.state = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.state.bind((LOOPBACK, emu.cfg.state_port))

    def send(self, text: str) -> None:
        self.cmd.sendto(text.encode(), self.addr)

    def ask(self, text: str, timeout: float = 3.0) -> str | None:
        self.send(text)
        return self.reply(timeout)

    def reply(self, timeout: float) -> str | None:
        self.cmd.settimeout(timeout)
        try:
            return self.cmd.recvfrom(2048)[0].decode()
        except (TimeoutError, socket.timeout):
            return None

    def states(self, seconds: float) -> list[tuple[float, str]]:
        out, end = [], time.monotonic() + seconds
        while (left := end - time.monotonic()) > 0:
            self.state.settimeout(left)
            try:
                out.append((time.monotonic(), self.state.recvfrom(2048)[0].decode("ascii")))
            except (TimeoutError, socket.timeout):
                break
        return out

    def close(self) -> None:
        self.cmd.close()
        self.state.close()


def emulator_log(emu):
    import pandas as pd

    return pd.read_parquet(Path(emu.log_dir) / "emulator.parquet")
