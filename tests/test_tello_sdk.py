"""Tello SDK wire format: command grammar and ranges, the state string against stock djitellopy's
parser, and the H.264 Annex-B datagram stream against FFmpeg's own demuxer."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import numpy as np
import pytest

from mirrorbench.flight import sdk

ROOT = Path(__file__).resolve().parents[1]
DJT_PY = ROOT / ".venv-djitellopy" / "bin" / "python"


# --------------------------------------------------------------------------- commands
@pytest.mark.parametrize("text,name,args", [
    ("command", "command", ()),
    ("takeoff", "takeoff", ()),
    ("forward 20", "forward", (20,)),
    ("back 500", "back", (500,)),
    ("cw 360", "cw", (360,)),
    ("go 30 0 -25 30", "go", (30, 0, -25, 30)),
    ("go 0 0 21 10", "go", (0, 0, 21, 10)),
    ("rc -100 0 100 5", "rc", (-100, 0, 100, 5)),
    ("speed 10", "speed", (10,)),
    ("port 18890 11112", "port", (18890, 11112)),
    ("flip L", "flip", ("l",)),
    ("battery?", "battery?", ()),
    ("  land\r\n", "land", ()),
])
def test_parse_accepts_sdk_range(text, name, args):
    c = sdk.parse_command(text)
    assert (c.name, c.args) == (name, args)


@pytest.mark.parametrize("text,reply", [
    ("forward 19", sdk.OUT_OF_RANGE),
    ("up 501", sdk.OUT_OF_RANGE),
    ("cw 0", sdk.OUT_OF_RANGE),
    ("go 20 -20 20 30", sdk.OUT_OF_RANGE),     # all within +-20
    ("go 600 0 0 30", sdk.OUT_OF_RANGE),
    ("go 30 0 0 5", sdk.OUT_OF_RANGE),         # speed < 10
    ("speed 101", sdk.OUT_OF_RANGE),
    ("flip x", sdk.OUT_OF_RANGE),
    ("forward", sdk.ERROR),
    ("forward 2.5", sdk.ERROR),
    ("takeoff now", sdk.ERROR),
    ("fly home", "unknown command: fly home"),
    ("rc 0 0 0", None),                         # malformed rc: silently ignored
    ("rc 0 101 0 0", None),
])
def test_parse_rejects_with_the_drones_reply(text, reply):
    with pytest.raises(sdk.CommandError) as e:
        sdk.parse_command(text)
    assert e.value.reply == reply


def test_motion_commands_are_not_retry_safe():
    for t in ("takeoff", "land", "forward 40", "cw 90", "go 30 0 -25 30", "flip f"):
        assert not sdk.parse_command(t).retry_safe, t
    for t in ("command", "streamon", "speed 50", "battery?", "stop"):
        assert sdk.parse_command(t).retry_safe, t
    assert not sdk.parse_command("rc 0 0 0 0").replies
    assert not sdk.parse_command("emergency").replies


def test_format_command_refuses_out_of_range():
    assert sdk.format_command("forward", 35) == "forward 35"
    with pytest.raises(sdk.CommandError):
        sdk.format_command("forward", 12)


def test_reply_is_ok_is_strict():
    assert sdk.reply_is_ok("ok") and sdk.reply_is_ok("OK\r\n")
    assert not sdk.reply_is_ok("unknown command: look")  # djitellopy's 'ok' in text would pass it
    assert not sdk.reply_is_ok(sdk.ERROR_NO_VALID_IMU)


# --------------------------------------------------------------------------- state string
STATE = {"pitch": -3, "roll": 2, "yaw": -178, "vgx": 4, "vgy": -1, "vgz": 0, "templ": 62,
         "temph": 65, "tof": 112, "h": 100, "bat": 87, "baro": 101.234, "time": 12,
         "agx": -52.0, "agy": 9.5, "agz": -998.25}


def test_format_state_exact_text():
    s = sdk.format_state(STATE)
    assert s == ("mid:-2;x:-200;y:-200;z:-200;mpry:0,0,0;pitch:-3;roll:2;yaw:-178;vgx:4;vgy:-1;"
                 "vgz:0;templ:62;temph:65;tof:112;h:100;bat:87;baro:101.23;time:12;agx:-52.00;"
                 "agy:9.50;agz:-998.25;\r\n")
    assert s.encode("ascii")


def test_format_state_rounds_integer_fields_half_away_from_zero():
    s = sdk.parse_state(sdk.format_state({**STATE, "pitch": -2.5, "roll": 2.5, "h": 99.4}))
    assert (s["pitch"], s["roll"], s["h"]) == (-3, 3, 99)


def test_parse_state_matches_stock_djitellopy():
    """Our parse of our string equals stock djitellopy 2.5.0's Tello.parse_state, value and type."""
    if not DJT_PY.exists():
        pytest.fail(f"{DJT_PY} missing: run `make djitellopy-venv` (make test does)")
    text = sdk.format_state(STATE) + "junk;nocolon;bat:x;"  # a bad int value is skipped by both
    code = ("import json,sys; from djitellopy import Tello; d=Tello.parse_state(sys.stdin.read());"
            "print(json.dumps({k: [type(v).__name__, v] for k, v in d.items()}))")
    out = subprocess.run([str(DJT_PY), "-c", code], input=text, capture_output=True, text=True,
                         timeout=60, check=True).stdout
    theirs = json.loads(out.strip().splitlines()[-1])
    ours = {k: [type(v).__name__, v] for k, v in sdk.parse_state(text).items()}
    assert ours == theirs
    assert theirs["mpry"] == ["str", "0,0,0"] and theirs["baro"][0] == "float"
    assert theirs["bat"] == ["int", 87]  # the later 'bat:x' did not overwrite it


def test_read_replies_are_parsed_by_djitellopy_rules():
    st = sdk.parse_state(sdk.format_state(STATE))
    assert int(sdk.format_read_reply("battery?", st)) == 87
    tof = sdk.format_read_reply("tof?", st)
    assert tof == "1120mm" and int(tof[:-2]) / 10 == 112  # djitellopy's query_distance_tof
    assert sdk.format_read_reply("height?", st) == "10dm"
    assert sdk.parse_state(sdk.format_read_reply("attitude?", st)) == {"pitch": -3, "roll": 2, "yaw": -178}


# --------------------------------------------------------------------------- video stream
def _frames(n, w=320, h=240, seed=0):
    """A textured scene panning sideways (real content, independent of the code under test)."""
    rng = np.random.default_rng(seed)
    base = (rng.random((h, w * 2, 3)) * 255).astype(np.uint8)
    import cv2
    base = cv2.GaussianBlur(base, (0, 0), 3)
    return [np.ascontiguousarray(base[:, 4 * i:4 * i + w]) for i in range(n)]


def test_packetizer_sps_pps_before_each_idr_and_datagram_limit(tmp_path):
    import av

    enc = sdk.AnnexBEncoder(320, 240, fps=10, gop_frames=5)
    frames = _frames(12)
    datagrams, per_frame = [], []
    for f in frames:
        d = sdk.packetize(enc.encode(f))
        per_frame.append(d)
        datagrams += d
    assert max(len(d) for d in datagrams) <= sdk.VIDEO_DATAGRAM_MAX
    for i, d in enumerate(per_frame):
        types = [sdk.nal_type(x) for x in sdk.split_annexb(b"".join(d))]
        if i % 5 == 0:  # an IDR frame: SPS datagram, PPS datagram, then the IDR
            assert [len(d[0]) < 64, sdk.nal_type(d[0]), sdk.nal_type(d[1])] == [True, 7, 8]
            assert sdk.NAL_IDR in types
        else:
            assert sdk.NAL_SPS not in types and sdk.NAL_IDR not in types
        assert len(d[-1]) < sdk.VIDEO_DATAGRAM_MAX  # a short datagram closes each frame
    # FFmpeg's own raw-h264 demuxer on the concatenated datagrams decodes every frame ...
    p = tmp_path / "stream.h264"
    p.write_bytes(b"".join(datagrams))
    with av.open(str(p), format="h264") as c:
        ref = [fr.to_ndarray(format="rgb24") for fr in c.decode(video=0)]
    assert len(ref) == len(frames)
    assert np.mean(np.abs(ref[7].astype(float) - frames[7])) < 6  # and it is the content sent
    # ... and our assembler + decoder gives the same frames, pixel for pixel.
    asm, dec, ours = sdk.FrameAssembler(), sdk.H264Decoder(), []
    for dg in datagrams:
        au = asm.feed(dg)
        if au:
            ours += [fr.to_ndarray(format="rgb24") for fr in dec.decode(au[0])]
    assert len(ours) == len(ref) and all(np.array_equal(a, b) for a, b in zip(ours, ref))


def test_packetizer_splits_a_full_last_chunk():
    body = b"\x00\x00\x00\x01\x41" + bytes(2 * sdk.VIDEO_DATAGRAM_MAX - 5)
    d = sdk.packetize([body])
    assert [len(x) for x in d] == [1460, 1459, 1] and b"".join(d) == body


def test_split_annexb_round_trip():
    s = b"\x00\x00\x00\x01\x67abc\x00\x00\x01\x68de\x00\x00\x00\x01\x65" + bytes(10)
    nals = sdk.split_annexb(s)
    assert b"".join(nals) == s and [sdk.nal_type(n) for n in nals] == [7, 8, 5]


def test_decoder_survives_lost_datagrams():
    enc = sdk.AnnexBEncoder(320, 240, fps=10, gop_frames=5)
    rng = np.random.default_rng(1)
    asm, dec, n = sdk.FrameAssembler(), sdk.H264Decoder(), 0
    for f in _frames(30):
        for dg in sdk.packetize(enc.encode(f)):
            if rng.random() < 0.1:
                continue
            au = asm.feed(dg)
            if au:
                n += len(dec.decode(au[0]))
    assert n >= 15  # frames keep coming (26 of 30 here); nothing raised
