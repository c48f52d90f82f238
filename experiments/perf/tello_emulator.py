"""The SDK emulator's timings on loopback, seen by our own client (``mirrorbench tello-sim`` as a
separate process, as a user runs it): launch -> ``command`` answered, ``command`` -> first state,
``streamon`` -> first decoded frame, state rate, received video frame rate, reply latency of a
read command, the emulator's camera rate and its CPU share. Prints one line per metric with n
and the spread; no ratio (nothing to compare against), so it states the machine load.

Run: ``.venv/bin/python experiments/perf/tello_emulator.py [--frames render|synthetic] [--launches N]``
"""

from __future__ import annotations

import argparse
import os
import signal
import socket
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

from mirrorbench.flight.tello_client import TelloLink  # noqa: E402


def free_ports(n):
    socks = [socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(n)]
    for s in socks:
        s.bind(("127.0.0.1", 0))
    ports = [s.getsockname()[1] for s in socks]
    for s in socks:
        s.close()
    return ports


def cpu_s(pid: int) -> float:
    f = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(f[11]) + int(f[12])) / os.sysconf("SC_CLK_TCK")


def session(frames: str, seconds: float, fps: int) -> dict:
    cp, sp, vp = free_ports(3)
    exe = ROOT / ".venv" / "bin" / "mirrorbench"
    t0 = time.monotonic()
    proc = subprocess.Popen([str(exe), "tello-sim", "--host", "127.0.0.1", "--cmd-port", str(cp), "--state-port",
                             str(sp), "--video-port", str(vp), "--frames", frames, "--fps", str(fps), "--quiet"],
                            cwd=ROOT)
    link = TelloLink("127.0.0.1", cp, sp, vp, local_ip="127.0.0.1", retries=0)
    link.open()
    out = {}
    try:
        r = None
        while time.monotonic() - t0 < 15:
            r = link.command("command", timeout_s=0.05)
            if r.ok:
                break
        out["launch_to_command_ok_s"] = time.monotonic() - t0
        tc = time.monotonic()
        link.wait_state(5.0)
        out["command_to_first_state_s"] = time.monotonic() - tc
        lat = []
        for _ in range(30):
            rr = link.command("battery?", timeout_s=2.0)
            if not rr.timed_out:
                lat.append(rr.latency_s)
        out["reply_latency_ms"] = [1000 * x for x in lat]
        ts = time.monotonic()
        link.command("streamon")
        first_any, first_content, last = None, None, -1
        while time.monotonic() - ts < 60:
            f = link.newest_frame(last, 0.5)
            if f is None:
                continue
            last = f.index
            first_any = first_any or time.monotonic() - ts
            if f.image.std() > 5:
                first_content = time.monotonic() - ts
                break
        out["streamon_to_first_frame_s"] = first_any
        out["streamon_to_first_rendered_frame_s"] = first_content
        s0, v0, c0, t_a = link.stats.state_datagrams, link.stats.video_frames, cpu_s(proc.pid), time.monotonic()
        time.sleep(seconds)
        dt = time.monotonic() - t_a
        out["state_rate_hz"] = (link.stats.state_datagrams - s0) / dt
        out["video_fps_received"] = (link.stats.video_frames - v0) / dt
        out["emulator_cpu_share_cores"] = (cpu_s(proc.pid) - c0) / dt
        out["decode_errors"] = link.stats.video_decode_errors
    finally:
        link.close()
        proc.send_signal(signal.SIGINT)
        proc.wait(timeout=30)
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", default="render", choices=("render", "synthetic"))
    ap.add_argument("--launches", type=int, default=3)
    ap.add_argument("--seconds", type=float, default=5.0, help="steady-state window per launch")
    ap.add_argument("--fps", type=int, default=30)
    a = ap.parse_args(argv)
    print(f"tello-sim on loopback, frames={a.frames}, fps={a.fps}, {a.launches} launches; "
          f"load average before: {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores", flush=True)
    runs = [session(a.frames, a.seconds, a.fps) for _ in range(a.launches)]
    for k in runs[0]:
        vals = []
        for r in runs:
            v = r[k]
            vals += v if isinstance(v, list) else ([v] if v is not None else [])
        if not vals:
            print(f"{k:38s} none")
            continue
        med = statistics.median(vals)
        print(f"{k:38s} median {med:8.3f}  min {min(vals):8.3f}  max {max(vals):8.3f}  (n={len(vals)})")
    print(f"load average after: {os.getloadavg()[0]:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
