"""``mirrorbench realism limits``: the smallest marker a dictionary is found at, and why.

For each dictionary and view angle, a grid of :data:`GRID` printed markers (random IDs, random
sub-pixel phase) is held in front of the scene's camera (mirror off) at the distance that makes
each marker's side ``s`` pixels, for every ``s`` of the sweep. *Side in pixels* is the marker's
vertical side in the image (``fx x side / z``), which a turn about the vertical axis (the view
angle) keeps. One Renderer per dictionary and angle: the room is rendered once (``spp``), the
grid's window once per side (``window_spp``) and composited into it, so the sensor, ISP and
encoder see a whole frame.

Each frame is then made by a chain of image-formation stages, each adding one thing to the one
before (:data:`STAGES`):

================  =================================================================================
``ideal_display`` the printed sheet area-sampled exactly (8 x 8 sub-samples a pixel, nearest texel),
                  each sub-sample encoded to sRGB first and then averaged (mixing in display values,
                  as a marker drawn by an image program is)
``ideal_linear``  the same, but the light averaged first and then encoded (what optics does)
``render``        the Mitsuba render (box reconstruction filter, thin-lens defocus), exposed as the
                  stream's auto exposure, sRGB, nothing else
``optics``        + the lens and pixel MTF and the veiling glare (``[sensor.mtf]``, ``[sensor.flare]``)
``sensor``        + shot and read noise, ADC, demosaic, the ISP's black offset (the whole sensor/ISP)
``stream``        + the H.264 link: what a Tello streams
================  =================================================================================

A marker counts as found when the dictionary's default ``cv2.aruco.ArucoDetector`` returns its ID
within half a side of where it is (the nested marker: its outer ID 35 in DICT_5X5_50). Frames of
the noisy stages are repeated (``frames``, fresh noise each; the first ``warmup`` not scored).

The limits and the report: :mod:`mirrorbench.bench.marker_limits_report`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from mirrorbench.errors import InputError
from mirrorbench.transforms import make_T, rot_y

DICTIONARIES = ("DICT_4X4_100", "DICT_6X6_1000", "nested")
STAGES = ("ideal_display", "ideal_linear", "render", "optics", "sensor", "stream")
DEFAULT_SIDES_PX = (8, 9, 10, 11, 12, 13, 14, 15, 16, 17, 18, 20, 22, 24)
DEFAULT_ANGLES_DEG = (0.0, 45.0)
#: Markers per frame (columns, rows) and their pitch in pixels (the window is fixed: one kernel).
GRID = (6, 4)
PITCH_PX = 64
#: The printed marker's side (m); its distance follows from the side in pixels.
MARKER_SIDE_M = 0.04
#: Sub-samples per pixel and axis of the ideal sheet.
IDEAL_SUBSAMPLES = 8
#: Texels per cell of the printed sheets (nearest filtering).
TEXELS_PER_CELL = 16
#: Scene overrides of each stage (the render and ideal stages share the exposure-only sensor).
_EXPOSURE_ONLY = ("sensor.shot_noise=false", "sensor.read_noise_e=0", "sensor.quantize=false",
                  "sensor.mtf.enabled=false", "sensor.flare.enabled=false", 'sensor.isp.demosaic="none"',
                  "sensor.isp.black_offset=0", "sensor.isp.denoise_strength=0", "sensor.isp.temporal_weight=1",
                  'video.codec="none"')
STAGE_OVERRIDES = {
    "ideal_display": _EXPOSURE_ONLY, "ideal_linear": _EXPOSURE_ONLY, "render": _EXPOSURE_ONLY,
    "optics": tuple(o for o in _EXPOSURE_ONLY if not o.startswith(("sensor.mtf", "sensor.flare"))),
    "sensor": ('video.codec="none"',),
    "stream": (),
}
NOISY_STAGES = ("sensor", "stream")


@dataclass(frozen=True)
class Sheet:
    """A printed marker: linear reflectance (H, W), sheet side and marker (black square) side (m),
    the ID the detector must return and the dictionary it looks in."""

    reflectance: np.ndarray
    sheet_m: float
    side_m: float
    marker_id: int
    dictionary: str


def make_sheet(dictionary: str, marker_id: int, side_m: float = MARKER_SIDE_M) -> Sheet:
    """The sheet of ``marker_id`` of ``dictionary`` (one white cell of margin), or of the nested
    marker (``dictionary = 'nested'``, its quiet zone; the detector looks for the outer ID)."""
    import cv2

    from mirrorbench.markers.nested import NestedMarker, aruco_dictionary
    from mirrorbench.render.scene_builder import INK_REFLECTANCE, PAPER_REFLECTANCE

    if dictionary == "nested":
        m = NestedMarker(side_m=side_m)
        tex = m.texture(max(1, TEXELS_PER_CELL // 4))
        sheet_m, det_dict, mid = m.texture_extent_m(max(1, TEXELS_PER_CELL // 4)), m.dictionary, m.outer_id
    else:
        d = aruco_dictionary(dictionary)
        cells = d.markerSize + 2
        tex = cv2.aruco.generateImageMarker(d, int(marker_id), cells * TEXELS_PER_CELL, borderBits=1)
        tex = np.pad(tex, TEXELS_PER_CELL, constant_values=255)
        sheet_m, det_dict, mid = side_m * (cells + 2) / cells, dictionary, int(marker_id)
    refl = INK_REFLECTANCE + (PAPER_REFLECTANCE - INK_REFLECTANCE) * (tex.astype(np.float32) / 255.0)
    return Sheet(refl.astype(np.float32), float(sheet_m), float(side_m), mid, det_dict)


def check_dictionary(name: str) -> None:
    import cv2

    if name != "nested" and not (name.startswith("DICT_") and hasattr(cv2.aruco, name)):
        raise InputError(f"realism limits: unknown dictionary {name!r}; use 'nested' or an OpenCV "
                         "predefined one such as DICT_4X4_100, DICT_6X6_1000")


@dataclass
class Layout:
    """The grid at one side length: each marker's plane pose in the camera frame and its expected
    image centre; the window (x0, y0, w, h)."""

    side_px: float
    distance_m: float
    T_cam_planes: list
    centres_px: np.ndarray
    window: tuple


def window_of(camera) -> tuple[int, int, int, int]:
    """The fixed render window: the grid's pitch x (columns, rows) centred on the principal point."""
    w, h = GRID[0] * PITCH_PX, GRID[1] * PITCH_PX
    x0 = int(round(camera.cx - w / 2))
    y0 = int(round(camera.cy - h / 2))
    return (max(0, x0), max(0, y0), min(w, camera.width - x0), min(h, camera.height - y0))


def layout(camera, side_px: float, angle_deg: float, rng: np.random.Generator) -> Layout:
    """Marker poses for ``side_px`` and the view angle (a turn about the marker's vertical axis)."""
    z = camera.fx * MARKER_SIDE_M / float(side_px)
    x0, y0, w, h = window_of(camera)
    R = np.diag([1.0, -1.0, -1.0]) @ rot_y(math.radians(angle_deg))
    poses, centres = [], []
    for i in range(GRID[1]):
        for j in range(GRID[0]):
            u = x0 + (j + 0.5) * PITCH_PX + rng.uniform(-0.5, 0.5)
            v = y0 + (i + 0.5) * PITCH_PX + rng.uniform(-0.5, 0.5)
            ray = camera.pixel_rays(np.array([[u, v]]))[0]
            p = ray * (z / ray[2])
            poses.append(make_T(R, p))
            centres.append((u, v))
    return Layout(float(side_px), z, poses, np.array(centres), (x0, y0, w, h))


def ideal_window(camera, lay: Layout, sheets, background: np.ndarray, display_exposure=None):
    """The window (h, w, 3) with every sheet area-sampled exactly; outside the sheets, the render
    ``background``. Each sheet's light is its reflectance x the irradiance the render gives it (the
    ratio of the two sums over the sheet). ``display_exposure`` (full-scale fraction per unit
    light): the sub-samples are encoded to sRGB before the average and the result is returned
    decoded back to light (the display-space mix); None: light is averaged."""
    from mirrorbench.sensor.isp import srgb_eotf, srgb_oetf

    x0, y0, w, h = lay.window
    n = IDEAL_SUBSAMPLES
    g = (np.arange(n) + 0.5) / n - 0.5
    out = background.astype(np.float64).copy()
    for T, sheet in zip(lay.T_cam_planes, sheets):
        # the sheet's footprint (pixels) from its projected corners
        half = sheet.sheet_m / 2
        corners = np.array([[-half, -half, 0], [half, -half, 0], [half, half, 0], [-half, half, 0]])
        pc = (T[:3, :3] @ corners.T).T + T[:3, 3]
        uv = camera.project(pc)
        u0, v0 = np.floor(uv.min(axis=0)).astype(int) - 1
        u1, v1 = np.ceil(uv.max(axis=0)).astype(int) + 1
        us, vs = np.arange(u0, u1 + 1), np.arange(v0, v1 + 1)
        shape = (len(vs), len(us), n, n)
        U = np.broadcast_to(us[None, :, None, None] + g[None, None, None, :], shape)
        V = np.broadcast_to(vs[:, None, None, None] + g[None, None, :, None], shape)
        rays = camera.pixel_rays(np.stack([U.ravel(), V.ravel()], axis=1))
        # ray-plane intersection in the camera frame: plane through T's origin, normal = its z
        nrm, o = T[:3, 2], T[:3, 3]
        t = (o @ nrm) / (rays @ nrm)
        P = rays * t[:, None] - o
        local = P @ T[:3, :3]  # plane coordinates (x right, y up)
        lx = (local[:, 0] + half) / sheet.sheet_m
        ly = (half - local[:, 1]) / sheet.sheet_m  # texture row 0 at the top
        inside = (lx >= 0) & (lx < 1) & (ly >= 0) & (ly < 1)
        H, W = sheet.reflectance.shape
        r = np.full(lx.shape, np.nan)
        r[inside] = sheet.reflectance[(ly[inside] * H).astype(int), (lx[inside] * W).astype(int)]
        r = r.reshape(len(vs), len(us), n * n)
        full = np.isfinite(r).all(axis=2)
        part = np.isfinite(r).any(axis=2)
        iv, iu = vs - y0, us - x0
        ok_v = (iv >= 0) & (iv < h)
        ok_u = (iu >= 0) & (iu < w)
        sub = out[np.ix_(iv[ok_v], iu[ok_u])]
        bg = sub.mean(axis=2)
        rr = r[np.ix_(ok_v, ok_u)]
        cnt = np.isfinite(rr).sum(axis=2)
        mean_r = np.where(cnt > 0, np.nansum(rr, axis=2) / np.maximum(cnt, 1), np.nan)
        m_full = full[np.ix_(ok_v, ok_u)]
        E = float(np.sum(bg[m_full]) / np.sum(mean_r[m_full]))  # irradiance (render units per reflectance)
        # per sub-sample light: sheet E r inside, background pixel value outside
        light = np.where(np.isfinite(rr), E * np.nan_to_num(rr), bg[..., None])
        if display_exposure is not None:
            k = float(display_exposure)
            mixed = srgb_eotf(np.mean(srgb_oetf(np.clip(light * k, 0, 1)), axis=2)) / k
        else:
            mixed = light.mean(axis=2)
        m_part = part[np.ix_(ok_v, ok_u)]
        for c in range(3):
            ch = sub[..., c]
            ch[m_part] = mixed[m_part]
            sub[..., c] = ch
        out[np.ix_(iv[ok_v], iu[ok_u])] = sub
    return out.astype(np.float32)


def found_markers(img_rgb: np.ndarray, lay: Layout, sheets, detectors: dict) -> np.ndarray:
    """(n_markers,) bool: the expected ID within half a side of each marker's expected centre."""
    import cv2

    gray = cv2.cvtColor(np.ascontiguousarray(img_rgb), cv2.COLOR_RGB2GRAY)
    by_dict: dict = {}
    for name in {s.dictionary for s in sheets}:
        corners, ids, _ = detectors[name].detectMarkers(gray)
        by_dict[name] = [] if ids is None else [(int(i), c.reshape(4, 2).mean(axis=0))
                                                for i, c in zip(ids.ravel(), corners)]
    out = np.zeros(len(sheets), dtype=bool)
    for k, (s, centre) in enumerate(zip(sheets, lay.centres_px)):
        out[k] = any(i == s.marker_id and np.linalg.norm(c - centre) < 0.5 * lay.side_px for i, c in by_dict[s.dictionary])
    return out


@dataclass
class LimitsRun:
    """Per marker-frame outcomes: rows of (dictionary, view_angle_deg, stage, side_px, marker, frame, found)."""

    records: list = field(default_factory=list)


def run_limits(scene, dictionaries=DICTIONARIES, angles=DEFAULT_ANGLES_DEG, sides=DEFAULT_SIDES_PX,
               stages=STAGES, frames: int = 6, warmup: int = 2, spp: int = 64, window_spp: int = 256,
               seed: int = 0, progress: bool = True) -> LimitsRun:
    """Render and score every (dictionary, angle, side, stage); see the module docstring."""
    import cv2
    from tqdm import tqdm

    from mirrorbench.markers.nested import aruco_dictionary
    from mirrorbench.optics import camera_model
    from mirrorbench.render import Renderer
    from mirrorbench.sensor.pipeline import make_postprocess

    for d in dictionaries:
        check_dictionary(d)
    for s in stages:
        if s not in STAGES:
            raise InputError(f"realism limits: unknown stage {s!r}; stages: {', '.join(STAGES)}")
    if frames <= warmup:
        raise InputError(f"realism limits: --frames ({frames}) must exceed --warmup ({warmup})")
    base = scene.with_overrides(["mirror.enabled=false", "sensor.enabled=true", "sensor.blur.enabled=false"]
                                + (['video.codec="h264"'] if scene.video.codec == "none" else []))
    cam = camera_model(base)
    run = LimitsRun()
    detectors = {}
    total = len(dictionaries) * len(angles) * len(sides)
    bar = tqdm(total=total, desc="marker limits", unit="side", disable=not progress)
    for di, dname in enumerate(dictionaries):
        for ai, angle in enumerate(angles):
            rng = np.random.default_rng([int(seed), di, ai, 0x11])
            n = GRID[0] * GRID[1]
            if dname == "nested":
                ids = [None] * n
            else:
                ids = rng.choice(aruco_dictionary(dname).bytesList.shape[0], size=n, replace=False)
            sheets = [make_sheet(dname, 0 if i is None else int(i)) for i in ids]
            for s in sheets:
                if s.dictionary not in detectors:
                    detectors[s.dictionary] = cv2.aruco.ArucoDetector(aruco_dictionary(s.dictionary),
                                                                      cv2.aruco.DetectorParameters())
            lay0 = layout(cam, sides[0], angle, rng)
            T_world_body = base.T_world_body()
            T_world_cam = T_world_body @ base.T_body_cam()
            planes = [{"name": f"m{k}", "image": None, "reflectance": s.reflectance,
                       "size_m": (s.sheet_m, s.sheet_m), "T_world_plane": T_world_cam @ T}
                      for k, (s, T) in enumerate(zip(sheets, lay0.T_cam_planes))]
            r = Renderer(base, textured_planes=planes)
            try:
                room = r.render(T_world_body, spp=spp, seed=int(seed))
                for side in sides:
                    lay = layout(cam, side, angle, rng)
                    poses = {f"m{k}": T_world_cam @ T for k, T in enumerate(lay.T_cam_planes)}
                    x0, y0, w, h = lay.window
                    win = r.render(T_world_body, spp=window_spp, seed=int(seed) + 1 + int(side * 10),
                                   plane_poses=poses, crop=lay.window)
                    frame = room.copy()
                    frame[y0:y0 + h, x0:x0 + w] = win
                    _score_side(run, base, cam, lay, sheets, frame, win, detectors, dname, angle, stages,
                                frames, warmup, seed, make_postprocess)
                    bar.update(1)
            finally:
                if hasattr(r, "close"):
                    r.close()
    bar.close()
    return run


def _score_side(run, base, cam, lay, sheets, frame, win, detectors, dname, angle, stages, frames, warmup,
                seed, make_postprocess) -> None:
    x0, y0, w, h = lay.window
    exposure = None
    for stage in stages:
        sc = base.with_overrides(list(STAGE_OVERRIDES[stage]) + [f"render.seed={int(seed)}"])
        img_lin = frame
        if stage.startswith("ideal"):
            if exposure is None:  # the exposure the stream's AE picks for this frame
                probe = make_postprocess(base.with_overrides(list(_EXPOSURE_ONLY)))
                probe(frame, 0)
                exposure = probe.sensor.last_info["e_per_unit"] / probe.sensor.fw_e
                probe.close()
            img_lin = frame.copy()
            img_lin[y0:y0 + h, x0:x0 + w] = ideal_window(
                cam, lay, sheets, win, display_exposure=exposure if stage == "ideal_display" else None)
        pp = make_postprocess(sc)
        n_frames = frames if stage in NOISY_STAGES else 1
        try:
            for f in range(n_frames):
                img = pp(img_lin, f)
                if stage in NOISY_STAGES and f < warmup:
                    continue
                hits = found_markers(img, lay, sheets, detectors)
                for k, hit in enumerate(hits):
                    run.records.append((dname, float(angle), stage, float(lay.side_px), k, f, bool(hit)))
        finally:
            pp.close()
