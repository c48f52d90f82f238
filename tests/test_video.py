"""Video link: H.264 round trip keeps count and order, is deterministic, PSNR at the default bitrate."""

import cv2
import numpy as np
import pytest

from mirrorbench.errors import InputError
from mirrorbench.sensor import VideoConfig, psnr, roundtrip
from mirrorbench.sensor.video import H264Link, synthetic_marker_sequence

BITS = 6  # frame number coded as 6 black/white blocks


def _numbered_frames(n, h=240, w=320):
    """Frames whose index is written as big binary blocks over a moving texture."""
    rng = np.random.default_rng(0)
    base = cv2.GaussianBlur((rng.random((h, w + n * 4, 3)) * 255).astype(np.uint8), (0, 0), 3)
    frames = []
    for i in range(n):
        f = np.ascontiguousarray(base[:, i * 4:i * 4 + w])
        for b in range(BITS):
            f[16:64, 16 + b * 48:16 + b * 48 + 40] = 255 if (i >> b) & 1 else 0
        frames.append(f)
    return frames


def _read_number(f):
    return sum(int(f[24:56, 24 + b * 48:24 + b * 48 + 24].mean() > 127) << b for b in range(BITS))


def test_h264_round_trip_keeps_count_and_order():
    frames = _numbered_frames(45)  # longer than one GOP (30)
    cfg = VideoConfig(codec="h264")
    out = roundtrip(frames, cfg)
    assert len(out) == len(frames)
    assert [_read_number(f) for f in out] == list(range(45))
    assert all(o.shape == f.shape and o.dtype == np.uint8 for o, f in zip(out, frames))
    assert not all(np.array_equal(o, f) for o, f in zip(out, frames))  # it is lossy


def test_h264_gop_and_determinism():
    frames = _numbered_frames(35, 120, 160)
    cfg = VideoConfig(codec="h264", gop_frames=10)
    link = H264Link(cfg, 160, 120)
    a = [link.send(f) for f in frames]
    assert [i for i, t in enumerate(link.frame_types) if t == "I"] == [0, 10, 20, 30]
    b = roundtrip(frames, cfg)
    assert all(np.array_equal(x, y) for x, y in zip(a, b))


def test_bitrate_controls_quality_and_size():
    frames = synthetic_marker_sequence(20, 240, 320, seed=3)
    res = {}
    for bps in (0.5e6, 3e6):
        link = H264Link(VideoConfig(codec="h264", bitrate_bps=bps), 320, 240)
        out = [link.send(f) for f in frames]
        res[bps] = (np.mean([psnr(f, o) for f, o in zip(frames, out)]), link.bytes_sent)
    assert res[3e6][0] > res[0.5e6][0] + 1.0
    # Rate control: bytes follow the (area-scaled) target within a factor 2.
    for bps, (_, nbytes) in res.items():
        target = bps * (320 * 240) / (960 * 720) * len(frames) / 30 / 8
        assert 0.3 * target < nbytes < 2.0 * target


def test_psnr_at_the_default_bitrate_full_resolution():
    """The Tello stream size and default bitrate on a synthetic marker sequence (printed)."""
    frames = synthetic_marker_sequence(30, 720, 960, seed=0)
    cfg = VideoConfig(codec="h264")
    out = roundtrip(frames, cfg)
    values = [psnr(f, o) for f, o in zip(frames, out)]
    print(f"\nH.264 {cfg.bitrate_bps / 1e6:.1f} Mbit/s GOP {cfg.gop_frames} 960x720: "
          f"PSNR mean {np.mean(values):.2f} dB, min {np.min(values):.2f} dB")
    # measured with PyAV/libx264: 39.15-39.16 dB mean, >= 37.98 dB min over seeds 0-2; a 1.5 dB
    # band around that measurement catches a changed bitrate, GOP or pixel format
    assert 37.6 < np.mean(values) < 40.7 and np.min(values) > 36.5


def test_jpeg_option():
    frames = synthetic_marker_sequence(3, 120, 160, seed=1)
    hi = roundtrip(frames, VideoConfig(codec="jpeg", jpeg_quality=95))
    lo = roundtrip(frames, VideoConfig(codec="jpeg", jpeg_quality=20))
    p_hi = np.mean([psnr(a, b) for a, b in zip(frames, hi)])
    p_lo = np.mean([psnr(a, b) for a, b in zip(frames, lo)])
    assert p_hi > p_lo + 3 and len(hi) == 3
    # Channel order survives (a pure red frame stays red).
    red = np.zeros((16, 16, 3), np.uint8)
    red[..., 0] = 200
    (r,) = roundtrip([red], VideoConfig(codec="jpeg"))
    assert r[..., 0].mean() > 150 and r[..., 2].mean() < 50


def test_odd_sizes_and_bad_frames():
    frames = [np.full((31, 45, 3), 100, np.uint8)] * 3
    out = roundtrip(frames, VideoConfig(codec="h264"))
    assert out[0].shape == (31, 45, 3) and abs(int(out[2].mean()) - 100) <= 2
    with pytest.raises(InputError):
        roundtrip([np.zeros((8, 8, 3), np.float32)], VideoConfig(codec="h264"))
    assert psnr(frames[0], frames[0]) == float("inf")
