"""Motion flow: RoIs, tracked 3D keypoints, and the object-centric canonical frame (paper IV-A).

The pieces, each in its own module:

* :mod:`~flora.flow.roi` — the RoI spec of a task class (reference image + named boxes, one file);
* :mod:`~flora.flow.relocate` — finding the boxes in an episode's first frame (SIFT + RANSAC by
  default, :mod:`~flora.flow.dino` for DINOv2 weights on disk), failing loudly when unsure;
* :mod:`~flora.flow.tracker` — the 3D point tracker interface and its pyramidal-LK default;
* :mod:`~flora.flow.canonical` — the canonical frame built from the scene at t = 0;
* :mod:`~flora.flow.generator` — :class:`FlowGenerator`, which the tracker node and
  ``flora flow extract`` (:mod:`~flora.flow.replay`) both drive, through
  :class:`~flora.flow.episodes.EpisodeFlow` (which frame belongs to which episode);
* :mod:`~flora.flow.motion_flow` — :class:`MotionFlow`, the output o_t.

:mod:`~flora.flow.sim_support` (reference specs and ground truth from the MuJoCo tasks) imports
the simulator and is not imported here.
"""

from flora.flow.camera import CameraIntrinsics
from flora.flow.canonical import CanonicalFrame, CanonicalFrameError
from flora.flow.episodes import EpisodeFlow, FrameOutcome
from flora.flow.generator import FlowConfig, FlowError, FlowGenerator, RoiSummary, StaleFrameError, roi_summaries
from flora.flow.motion_flow import MotionFlow
from flora.flow.relocate import RelocationConfig, RelocationError, Relocator, RoiLocation, SiftRelocator
from flora.flow.roi import Anchor, Box, FrameSpec, RoiSpec, RoiSpecError
from flora.flow.tracker import LKConfig, LKTracker, PointTracker, RgbdFrame, TrackState

__all__ = [
    "Anchor",
    "Box",
    "CameraIntrinsics",
    "CanonicalFrame",
    "CanonicalFrameError",
    "EpisodeFlow",
    "FlowConfig",
    "FlowError",
    "FlowGenerator",
    "FrameOutcome",
    "FrameSpec",
    "LKConfig",
    "LKTracker",
    "MotionFlow",
    "PointTracker",
    "RelocationConfig",
    "RelocationError",
    "Relocator",
    "RgbdFrame",
    "RoiLocation",
    "RoiSpec",
    "RoiSpecError",
    "RoiSummary",
    "SiftRelocator",
    "StaleFrameError",
    "TrackState",
    "roi_summaries",
]
