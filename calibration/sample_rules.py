"""What makes a camera frame a sample (one home, read by the collection, the commission command and the benchmarks).

No OpenCV or torch here, so a command line can state the rules in its help without importing the collection.
The figures behind each value: calibration/DECISIONS.md.
"""

from __future__ import annotations

DISTINCT_COUNTS = 1.5e5  # this near (6-gauge distance) a taken sample is a duplicate: ~0.03 mm of shape on the twin
MAX_GAP_S = 0.05  # the strain samples bracketing a camera frame must be this close to it
HOLD_SPEED_MM_S = 4.0  # moving faster than this between used frames, the patch is not held still: no label
BLUR_SPEED_MM_S = 400.0  # faster than this a frame is blurred (the rule for a rendered test video: held or not)
REST_FLAT_MM = 0.2  # a sample this close to flat (every |z|) gives the patch's rest reading
BEYOND_RANGE_SHARE = 0.98  # a cell whose held-still frames read saturated this often is beyond the patch's range
BEYOND_RANGE_FRAMES = 50  # ... once this many of its frames were seen saturated (a few attempts at it)
