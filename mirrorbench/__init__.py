"""mirrorbench: optics-accurate synthetic benchmark for mirrored field-of-view vision landing.

Conventions (see docs/conventions.md): SI units inside the code; transforms are named by frames,
``T_a_b`` maps coordinates of frame ``b`` into frame ``a`` (``p_a = T_a_b @ p_b``).
Camera frame: OpenCV (x right, y down, z forward). Body frame: FRD (x forward, y right,
z down), origin at the IMU. World frame: x forward (toward the marker at yaw 0), y left,
z up, floor at z = 0. Marker frame: origin at the marker centre, x right, y toward the
printed top edge, z out of the face (OpenCV ArUco convention).
"""

__version__ = "0.1.0"
