"""The Tello's video link: H.264 (libx264 through PyAV) or JPEG round trip of uint8 RGB frames.

The Tello streams raw H.264 (yuv420p, 960x720, 30 fps) over UDP at the bitrate its SDK
``setbitrate`` command picks (1-5 Mbit/s or auto), with IDR frames on request / about once a
second. :class:`H264Link` encodes each frame as it arrives and decodes it right back, so a
detector sees the artefacts of a live low-latency encoder: no B-frames, no look-ahead
(``tune=zerolatency``), constant-bitrate VBV with a 1 s buffer, fixed GOP, no scene-cut IDRs.
One encoder thread, so the same frames give the same decoded frames.

Frames are RGB uint8 (H, W, 3) in and out. Odd sizes are padded to even for 4:2:0 chroma and
cropped back. ``bitrate_bps`` is defined at 960x720; with ``scale_bitrate`` smaller frames get
the same bits per pixel.
"""

from __future__ import annotations

import fractions

import numpy as np

from mirrorbench.errors import InputError
from mirrorbench.config.sensor import VideoConfig
from mirrorbench.config.tello import TELLO_HEIGHT, TELLO_WIDTH

TELLO_STREAM_AREA = TELLO_WIDTH * TELLO_HEIGHT


def psnr(reference: np.ndarray, test: np.ndarray, peak: float = 255.0) -> float:
    """Peak signal-to-noise ratio in dB over all pixels and channels (inf when identical)."""
    a = np.asarray(reference, dtype=np.float64)
    b = np.asarray(test, dtype=np.float64)
    if a.shape != b.shape:
        raise InputError(f"psnr: shapes differ: {a.shape} vs {b.shape}")
    mse = float(np.mean((a - b) ** 2))
    return float("inf") if mse == 0 else 10.0 * np.log10(peak**2 / mse)


def _check_frame(frame: np.ndarray) -> np.ndarray:
    f = np.asarray(frame)
    if f.dtype != np.uint8 or f.ndim != 3 or f.shape[2] != 3:
        raise InputError(f"video link: expected a uint8 RGB frame (H, W, 3), got {f.dtype} {f.shape}")
    return f


class H264Link:
    """Streaming H.264 encoder + decoder (one frame in, the decoded frame out).

    Parameters
    ----------
    cfg : VideoConfig
    width, height : frame size in pixels (all frames of a stream share it).
    """

    def __init__(self, cfg: VideoConfig, width: int, height: int):
        import av

        self.cfg, self.width, self.height = cfg, int(width), int(height)
        self.pw, self.ph = self.width + self.width % 2, self.height + self.height % 2
        scale = (self.width * self.height) / TELLO_STREAM_AREA if cfg.scale_bitrate else 1.0
        self.bitrate_bps = int(max(1e4 * scale, cfg.bitrate_bps * scale))
        kbps = max(1, self.bitrate_bps // 1000)
        enc = av.CodecContext.create("libx264", "w")
        enc.width, enc.height, enc.pix_fmt = self.pw, self.ph, "yuv420p"
        enc.time_base = fractions.Fraction(1, cfg.fps)
        enc.framerate = fractions.Fraction(cfg.fps, 1)
        enc.bit_rate = self.bitrate_bps
        enc.gop_size = cfg.gop_frames
        enc.thread_count = 1
        enc.options = {
            "preset": cfg.preset, "tune": "zerolatency", "profile": cfg.profile,
            "x264-params": (f"keyint={cfg.gop_frames}:min-keyint={cfg.gop_frames}:scenecut=0:bframes=0:"
                            f"threads=1:vbv-maxrate={kbps}:vbv-bufsize={kbps}"),
        }
        self._enc = enc
        self._dec = av.CodecContext.create("h264", "r")
        self._dec.thread_count = 1
        self._pts = 0
        self.bytes_sent = 0
        self.frame_types: list[str] = []

    def send(self, frame: np.ndarray) -> np.ndarray:
        """Encode one RGB frame and return its decoded RGB frame (same shape)."""
        import av

        f = _check_frame(frame)
        if f.shape[:2] != (self.height, self.width):
            raise InputError(f"video link: frame {f.shape[1]}x{f.shape[0]} differs from the stream's "
                             f"{self.width}x{self.height}")
        if (self.pw, self.ph) != (self.width, self.height):
            f = np.pad(f, ((0, self.ph - self.height), (0, self.pw - self.width), (0, 0)), mode="edge")
        vf = av.VideoFrame.from_ndarray(np.ascontiguousarray(f), format="rgb24").reformat(format="yuv420p")
        vf.pts = self._pts
        self._pts += 1
        decoded = []
        for pkt in self._enc.encode(vf):
            self.bytes_sent += pkt.size
            decoded += self._dec.decode(pkt)
        if len(decoded) != 1:  # zerolatency emits one packet per frame; anything else is a bug
            raise InputError(f"video link: encoder returned {len(decoded)} frames for one input "
                             "(expected 1 with tune=zerolatency)")
        out = decoded[0]
        pt = out.pict_type
        self.frame_types.append(getattr(pt, "name", None) or {1: "I", 2: "P", 3: "B"}.get(int(pt), str(pt)))
        rgb = out.to_ndarray(format="rgb24")
        return np.ascontiguousarray(rgb[: self.height, : self.width])

    def close(self) -> None:
        """Flush the encoder (nothing is pending with zerolatency) and drop both codecs."""
        try:
            for pkt in self._enc.encode(None):
                self.bytes_sent += pkt.size
        except Exception:  # noqa: BLE001 - flushing a finished stream may raise EOF
            pass
        self._enc = self._dec = None


class JPEGLink:
    """JPEG round trip of each frame (OpenCV, baseline 4:2:0, ``jpeg_quality``)."""

    def __init__(self, cfg: VideoConfig, width: int = 0, height: int = 0):
        self.cfg = cfg
        self.bytes_sent = 0

    def send(self, frame: np.ndarray) -> np.ndarray:
        import cv2

        f = _check_frame(frame)
        ok, buf = cv2.imencode(".jpg", f[..., ::-1], [cv2.IMWRITE_JPEG_QUALITY, int(self.cfg.jpeg_quality)])
        if not ok:
            raise InputError("video link: JPEG encoding failed")
        self.bytes_sent += buf.size
        return np.ascontiguousarray(cv2.imdecode(buf, cv2.IMREAD_COLOR)[..., ::-1])

    def close(self) -> None:
        pass


class NullLink:
    """No compression: frames pass unchanged."""

    def __init__(self, cfg: VideoConfig | None = None, width: int = 0, height: int = 0):
        self.bytes_sent = 0

    def send(self, frame: np.ndarray) -> np.ndarray:
        return _check_frame(frame)

    def close(self) -> None:
        pass


def make_link(cfg: VideoConfig, width: int, height: int):
    """The link object for ``cfg.codec`` ('none' | 'h264' | 'jpeg')."""
    return {"none": NullLink, "h264": H264Link, "jpeg": JPEGLink}[cfg.codec](cfg, width, height)


def roundtrip(frames, cfg: VideoConfig | None = None) -> list[np.ndarray]:
    """Send a whole sequence of uint8 RGB frames through a fresh link; decoded frames, in order."""
    cfg = cfg or VideoConfig(codec="h264")
    frames = [_check_frame(f) for f in frames]
    if not frames:
        return []
    h, w = frames[0].shape[:2]
    link = make_link(cfg, w, h)
    try:
        return [link.send(f) for f in frames]
    finally:
        link.close()


def synthetic_marker_sequence(n: int, height: int = 720, width: int = 960, seed: int = 0) -> list[np.ndarray]:
    """A test sequence (uint8 RGB): the nested marker in perspective on a textured grey floor,
    drifting and turning slowly, with mild sensor-like noise. For link tests and PSNR figures."""
    import cv2

    from mirrorbench.markers import NestedMarker

    rng = np.random.default_rng(seed)
    tex = NestedMarker().texture(8)
    floor = cv2.GaussianBlur(rng.normal(110, 25, size=(height * 2, width * 2)).astype(np.float32), (0, 0), 2.0)
    s = tex.shape[0]
    src = np.float32([[0, 0], [s, 0], [s, s], [0, s]])
    frames = []
    for i in range(n):
        cx, cy = width * (0.45 + 0.002 * i), height * (0.55 - 0.001 * i)
        a, half = 0.01 * i, 0.18 * min(width, height)
        top, bottom = half * 0.7, half  # perspective: the far edge is shorter
        c, sn = np.cos(a), np.sin(a)
        pts = np.float32([[-top, -half * 0.8], [top, -half * 0.8], [bottom, half * 0.8], [-bottom, half * 0.8]])
        dst = (pts @ np.float32([[c, sn], [-sn, c]])) + np.float32([cx, cy])
        H = cv2.getPerspectiveTransform(src, dst)
        ox, oy = int(2 * i) % width, int(i) % height
        g = floor[oy:oy + height, ox:ox + width].copy()
        warped = cv2.warpPerspective(tex.astype(np.float32), H, (width, height), flags=cv2.INTER_AREA)
        mask = cv2.warpPerspective(np.ones_like(tex, np.float32), H, (width, height), flags=cv2.INTER_AREA)
        g = g * (1 - mask) + (warped * 0.85 + 15) * mask
        g = g + rng.normal(0, 2.0, size=g.shape)
        rgb = np.stack([g * 1.02, g, g * 0.95], axis=-1)
        frames.append(np.clip(np.rint(rgb), 0, 255).astype(np.uint8))
    return frames


def link_psnr(frames, cfg: VideoConfig) -> dict:
    """Round-trip ``frames`` through ``cfg``'s link: PSNR (dB) per frame, mean, min, and Mbit/s."""
    frames = [_check_frame(f) for f in frames]
    h, w = frames[0].shape[:2]
    link = make_link(cfg, w, h)
    try:
        values = [psnr(f, link.send(f)) for f in frames]
    finally:
        link.close()
    mbps = link.bytes_sent * 8 * cfg.fps / len(frames) / 1e6
    return {"psnr_db": values, "mean_db": float(np.mean(values)), "min_db": float(np.min(values)),
            "mbit_s": mbps}

