"""Marker vision: blue-marker detection and identity, pixels → plane → joint angles; camera and plane calibration."""

from rig.vision._blobs import Blob, find_blobs
from rig.vision._calibration_file import Calibration, PlanePose, calibration_from_dict, load_calibration
from rig.vision._config import MarkerConfig, load_marker_config, marker_config_from_dict
from rig.vision._detector import Detection, MarkerDetector
from rig.vision._identify import NAMES as MARKER_NAMES
from rig.vision._tune import propose_marker_config

__all__ = [
    "MARKER_NAMES", "Blob", "Calibration", "Detection", "MarkerConfig", "MarkerDetector", "PlanePose",
    "calibration_from_dict", "find_blobs", "load_calibration", "load_marker_config", "marker_config_from_dict",
    "propose_marker_config",
]

from rig.vision._board import (
    Board, BoardDetection, BoardDetector, aruco_dictionary, board_from_dict, make_board, parse_size,
)
from rig.vision._board_print import board_texture, write_board
from rig.vision._calibrate import IntrinsicsResult, View, calibrate_views, detect_images, list_images
from rig.vision._calibrate_live import camera_frames, collect_views
from rig.vision._calibrate_plane import (
    calibrate_plane, calibrate_plane_from_references, draw_plane_axes, load_references, plane_from_board,
)
from rig.vision._calibrate_uncertainty import add_uncertainty, marker_uncertainty

__all__ += [
    "Board", "BoardDetection", "BoardDetector", "IntrinsicsResult", "View", "add_uncertainty", "aruco_dictionary",
    "board_from_dict", "board_texture", "calibrate_plane", "calibrate_plane_from_references", "calibrate_views",
    "camera_frames", "collect_views", "detect_images", "draw_plane_axes", "list_images", "load_references",
    "make_board", "marker_uncertainty", "parse_size", "plane_from_board", "write_board",
]
