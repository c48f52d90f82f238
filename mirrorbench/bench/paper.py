"""The paper's numbers that the reports compare against (Cheng et al., "Autonomous Landing Strategy
for Micro-UAV with Mirrored Field-of-View Expansion", *Sensors* 2024, 24, 6889).

Every number a report prints as "the paper's" is defined here, next to where in the paper it comes
from (``*_SOURCE``); no other module of the report layer holds a paper number. Units as the paper
gives them (cm, m, FPS) and said in the names.
"""

from __future__ import annotations

#: How the reports cite the paper.
CITATION = "Cheng et al., *Sensors* 2024, 24, 6889"

# ----------------------------------------------------------------------------- Table 1 (Section 4.1)
TABLE1_SOURCE = "Table 1 and Section 4.1"
#: The horizontal distances of Table 1, cm (160 to 420 cm every 20 cm).
PAPER_DISTANCES_CM = list(range(160, 421, 20))
#: Table 1: "average frame rate of landing marker recognition", FPS, at :data:`PAPER_DISTANCES_CM`.
PAPER_TABLE1 = {
    "OpenCV + CRA": [85.65, 85.59, 83.24, 82.96, 85.80, 85.60, 86.02, 86.02, 80.78, 75.44, 55.60, 44.29,
                     17.43, 7.36],
    "OpenCV": [74.82, 74.63, 73.88, 72.03, 68.44, 69.74, 72.94, 66.62, 62.29, 60.21, 45.56, 31.12,
               11.76, 2.02],
}
#: Section 4.1: the rig of Table 1 -- the MAV on a tripod, camera 150 cm above the floor, the
#: marker (outer side 25 cm) lying flat on the floor, distances stepped every 20 cm, and the frame
#: rate averaged over 30 s at each distance.
TABLE1_CAMERA_HEIGHT_CM = 150.0
TABLE1_MARKER_SIDE_CM = 25.0
TABLE1_STEP_CM = 20.0
TABLE1_WINDOW_S = 30.0
#: Section 4.1 text: "an average frame rate increase of 12.55 FPS" of OpenCV + CRA over OpenCV
#: (the mean of Table 1's fourteen differences, 12.551 FPS, rounds to it).
PAPER_CRA_GAIN_FPS = 12.55
#: Section 4.1: "Considering the camera's sampling rate of 30 FPS, if the landing marker
#: recognition frequency exceeds the camera's sampling rate, real-time detection can be achieved."
CAMERA_FPS = 30.0
#: Section 4.1: what the paper blames for the drop at 400-420 cm.
PAPER_FAR_END_CAUSES = ("the camera's resolution and depth of field (the image becomes blurred) and the "
                        "narrowing angle between the marker and the optical axis")

# ----------------------------------------------------------------------------- range (Section 3.1)
RANGE_SOURCE = "Section 3.1"
#: Section 3.1: a 25 cm marker perpendicular to the optical axis is recognised up to a horizontal
#: distance of 9 +/- 1 m by OpenCV ArUco and 11 +/- 1 m with the contour extraction (CRA),
#: "depending on lighting conditions". The paper gives no sample size or interval rule.
RANGE_MARKER_SIDE_M = 0.25
PAPER_RANGE_M = {"opencv": (9.0, 1.0), "opencv+cra": (11.0, 1.0)}
#: Section 3.1: the far stage begins at "more than 30 times the size of the external target", the
#: near stage below 5 times.
FAR_STAGE_SIDES = 30.0
NEAR_STAGE_SIDES = 5.0
