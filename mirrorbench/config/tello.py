"""The DJI Tello's camera facts: the authors' stream calibration and the lens and sensor derived
from real Tello photos (docs/facts.md). Pure data: the optics and sensor stages build their models
and defaults from these numbers. Units: SI (metres), pixels of the 960x720 stream."""

from __future__ import annotations

#: Tello stream intrinsics and distortion from the authors' public calibration (docs/facts.md).
TELLO_WIDTH, TELLO_HEIGHT = 960, 720
#: Frame width (px) that every absolute pixel parameter (detector windows and perimeters, ROI pads,
#: reprojection gates, controller targets, noise-budget regions) is quoted for; they scale with
#: ``camera.width / REFERENCE_WIDTH_PX`` on other frames (tiny test renders).
REFERENCE_WIDTH_PX = TELLO_WIDTH
TELLO_FX, TELLO_FY = 917.81827939, 917.18708274
TELLO_CX, TELLO_CY = 476.59532407, 355.80783597
TELLO_DIST = (3.27275201e-03, -3.06212395e-01, -5.33889749e-05, -1.44196789e-03, 1.26527880e00)

#: The Tello's lens and sensor, derived from the calibration and the facts of real Tello photos
#: (docs/facts.md, "Facts from real Tello photos"; EXIF of 2592x1936 photos, model RZ001):
#:
#: - focal length: 1.98 mm (EXIF) -- a fact;
#: - native pixel pitch: 1.98 mm / 1860 px (fx of a checkerboard calibration at 2592x1936)
#:   = 1.065 um (derived);
#: - the 960x720 stream: fx = 917.8 px is 1860 / 917.8 = 2.03 native pixels per stream pixel, a
#:   central crop of 1946 x 1459 native pixels scaled down 2.03x: 4.11 native pixels per stream
#:   pixel by area (derived; DJI's 82.6 deg is the full sensor's diagonal, the stream spans 55 deg
#:   horizontally, 66 deg diagonally);
#: - f-number 2.2: ASSUMPTION -- the EXIF value, taken as the physical aperture of the fixed lens;
#:   aperture radius f / (2 N) = 0.45 mm;
#: - focus distance: ASSUMPTION -- a fixed-focus module set at the hyperfocal distance for a circle
#:   of confusion of one stream pixel (2.16 um on the sensor): H = f^2 / (N c) + f = 0.83 m, so
#:   everything from H / 2 = 0.41 m to infinity is blurred by at most one stream pixel.
TELLO_FOCAL_LENGTH_M = 1.98e-3
TELLO_FULL_RES_FX_PX = 1860.0
TELLO_NATIVE_PIXEL_PITCH_M = TELLO_FOCAL_LENGTH_M / TELLO_FULL_RES_FX_PX
#: Native pixels along one stream pixel (linear) and per stream pixel (area).
TELLO_STREAM_BINNING = TELLO_FULL_RES_FX_PX / TELLO_FX
TELLO_NATIVE_PIXELS_PER_STREAM_PIXEL = TELLO_STREAM_BINNING**2
#: One stream pixel's pitch on the sensor (m).
TELLO_PIXEL_PITCH_M = TELLO_FOCAL_LENGTH_M / TELLO_FX
TELLO_F_NUMBER = 2.2  # assumption: the EXIF value
TELLO_APERTURE_RADIUS_M = TELLO_FOCAL_LENGTH_M / (2 * TELLO_F_NUMBER)
TELLO_FOCUS_DISTANCE_M = TELLO_FOCAL_LENGTH_M**2 / (TELLO_F_NUMBER * TELLO_PIXEL_PITCH_M) + TELLO_FOCAL_LENGTH_M
