"""The paper's numbers that the reports compare against (Cheng et al., *Sensors* 2024, 24, 6889).

Every number a report prints as "the paper's" is defined here, with where in the paper it comes
from. Units as the paper gives them (cm, FPS); no other module holds a paper number.
"""

from __future__ import annotations

#: Table 1 (Section 4.1): the horizontal distances, cm (160 to 420 cm every 20 cm).
PAPER_DISTANCES_CM = list(range(160, 421, 20))
#: Table 1 (Section 4.1): average frame rate of successful recognition over 30 s, FPS, at
#: :data:`PAPER_DISTANCES_CM` (camera 150 cm up on a tripod, 25 cm marker on the floor).
PAPER_TABLE1 = {
    "OpenCV + CRA": [85.65, 85.59, 83.24, 82.96, 85.80, 85.60, 86.02, 86.02, 80.78, 75.44, 55.60, 44.29,
                     17.43, 7.36],
    "OpenCV": [74.82, 74.63, 73.88, 72.03, 68.44, 69.74, 72.94, 66.62, 62.29, 60.21, 45.56, 31.12,
               11.76, 2.02],
}
#: Section 4.1: the camera's frame rate; the paper calls recognition "real time" above it.
CAMERA_FPS = 30.0
