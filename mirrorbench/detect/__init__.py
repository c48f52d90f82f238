"""detect stage: OpenCV ArUco, the paper's contour recognition (CRA), the fused coarse-to-fine
detector, and ``mirrorbench detect``.

Every detector takes a uint8 gray/BGR frame of its camera's size and returns
:class:`Detection` records: view ('forward' | 'mirror'), marker ('outer' | 'inner' |
'unknown'), id (or None), corners in ORIGINAL frame pixels in the printed marker's order TL, TR,
BR, BL in both views (in the mirror view corner i is the image of the real corner i, as in the
ground truth), method ('opencv' | 'cra') and a score.

Design choices (details in each module):

- views (:mod:`.regions`): the split is the mirror geometry's chief-ray transition per column;
  the mirror region is flipped top-to-bottom before detection and mapped back point by point
  (identity-preserving, so no corner reordering is needed); regions overlap by 16 px across
  the defocused split band and a quad belongs to the view on whose side its centre lies;
- OpenCV (:mod:`.opencv_aruco`): DICT_5X5_50, one adaptive-threshold window (9 px; a 5 px
  pass where it rejected candidates but decoded nothing), minimum perimeter in absolute pixels
  (so crops and ROIs look for the same sizes), OpenCV's contour corner refinement then an
  edge-line fit of the border (:mod:`.refine`; the thin quiet zone biases corner windows by
  1-2 px on dark floors);
- CRA (:mod:`.cra`): the paper's five steps with the authors' thresholds (pixel thresholds
  scaled by width / 960), per view; false quads are rejected by convexity, a dark border ring
  against a brighter surround, a non-uniform interior and, when cells are >= 3 px, a dictionary
  lookup (another ID rejects); corner order from the decoded bits or else from the rig's prior
  (printed top up in the view image). ``CRAParams.authors()`` is the authors' code path exactly
  (whole unflipped frame, their opposite-edge rule, the last passing contour);
- fused (:mod:`.fused`): OpenCV per view (the two views on two threads), the nested marker completed (the outer looked for
  around a decoded inner one and vice versa: OpenCV keeps only the innermost of nested
  candidates), CRA only where it found nothing (and only if no view found the marker), outer
  ranked before inner, per-stage call counts and times in ``.stats``, optional ROI tracking;
- authors (:mod:`.authors`): "OpenCV + CRA (authors)", their loop as their public code runs it
  (OpenCV defaults on the split-and-flipped frame, their CRA on the whole frame when nothing
  decodes).
"""

from mirrorbench.detect.authors import AuthorsDetector
from mirrorbench.detect.cra import CRADetector, CRAParams
from mirrorbench.detect.fused import FusedDetector
from mirrorbench.detect.opencv_aruco import ArucoParams, OpenCVArucoDetector
from mirrorbench.detect.regions import ViewLayout, ViewRegion
from mirrorbench.detect.types import Detection, read_image, to_gray

__all__ = ["ArucoParams", "AuthorsDetector", "CRADetector", "CRAParams", "Detection", "FusedDetector",
           "OpenCVArucoDetector", "ViewLayout", "ViewRegion", "read_image", "to_gray"]
