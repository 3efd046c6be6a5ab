"""Multi-object tracking of image detections: ByteTrack with serializable state.

Used when a robot sends detections without track ids. The tracker is a pure
function (:func:`update`) of a :class:`TrackerState` record, which the state
store keeps between windows (``to_bytes`` / ``from_bytes``).
"""

from pgg.tracking.bytetrack import check_detections, update, update_many
from pgg.tracking.config import ByteTrackConfig
from pgg.tracking.mot import MotSequence, read_mot
from pgg.tracking.state import LOST, TRACKED, TrackerState

__all__ = ["LOST", "TRACKED", "ByteTrackConfig", "MotSequence", "TrackerState",
           "check_detections", "read_mot", "update", "update_many"]
