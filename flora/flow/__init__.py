"""Motion flow: RoIs, tracked 3D keypoints, and the object-centric canonical frame (paper IV-A)."""

from flora.flow.motion_flow import MotionFlow

__all__ = ["MotionFlow"]
