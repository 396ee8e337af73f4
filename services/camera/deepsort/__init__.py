"""DeepSORT multi-object tracking on image boxes, structured as nwojke/deep_sort.

Module map (one concept each):

- ``detection.py``        a detection: box, score, class probabilities, appearance vector
- ``kalman_filter.py``    stateless constant-velocity Kalman filter on (cx, cy, aspect, h)
- ``linear_assignment.py`` Hungarian matching, matching cascade, Mahalanobis gate
- ``iou_matching.py``     IoU cost for tentative / just-lost tracks
- ``nn_matching.py``      cosine distance to a per-track gallery of appearance vectors
- ``track.py``            one track: its state, hits, misses, tentative/confirmed/deleted
- ``tracker.py``          the tracker: owns tracks and the id counter; predict + update

Differences from the reference: time is in seconds from capture stamps (``dt`` varies),
the cascade is ordered by time since the last update, and the process noise is a white
acceleration model whose variance scales with ``dt``. Pure numpy/scipy, no I/O.
"""

from services.camera.deepsort.detection import Detection
from services.camera.deepsort.kalman_filter import CHI2INV95, KalmanFilter, KalmanParams
from services.camera.deepsort.nn_matching import NearestNeighborDistanceMetric
from services.camera.deepsort.track import Track, TrackState
from services.camera.deepsort.tracker import Tracker, TrackerParams

__all__ = ["CHI2INV95", "Detection", "KalmanFilter", "KalmanParams", "NearestNeighborDistanceMetric", "Track",
           "TrackState", "Tracker", "TrackerParams"]
