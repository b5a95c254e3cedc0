"""A rerun recording of scored demonstrations: what ``flora learn --rerun`` and ``flora reward score --rerun`` write.

One ``.rrd`` file (open it with ``rerun FILE``), one entity path per demo, ``demos/<bag stem>/``:

* ``camera/rgb`` — the colour frame, when asked for and the bag has the camera topic (JPEG-compressed);
* ``flow/points`` — the tracked points in the canonical frame, one class id (and colour) per RoI;
* ``reward/potential``, ``reward/stage``, ``reward/milestone``, ``reward/shaped`` — the artifact's
  evaluation of the demo by :func:`flora.reward.score_episode`, as the nodes run it online (it stops
  at the first success, so these series can be shorter than the demo);
* ``labels/stage`` — the stage labels the search was given (``flora learn`` only);
* ``oracle/stage``, ``oracle/progress`` — the simulator's truth, when the bag has it.

Everything is on two timelines: ``step`` (the frame index in the demo, 0 = o_0) and ``stamp``
(the frame's header stamp), so one demo's frames, points and curves line up in the viewer and
demos can be compared step by step. All rerun calls go through :class:`flora.viz.RerunLog`.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from flora.learning.dataset import Demo
from flora.reward import ScoredStep
from flora.viz import RerunLog

__all__ = ["DemoRecording"]


class DemoRecording:
    """Collects demos into one recording; use as a context manager (or call :meth:`close`)."""

    def __init__(self, path: str | Path, frames: bool = True, jpeg_quality: int | None = 85,
                 application_id: str = "flora_rewards") -> None:
        self.path = Path(path)
        self.frames = frames
        self.jpeg_quality = jpeg_quality
        self._log = RerunLog(self.path, application_id)
        self._taken: set[str] = set()
        self.frames_logged = 0

    def entity(self, demo: Demo) -> str:
        """``demos/<bag stem>``, made safe for an entity path and unique within this recording."""
        base = "demos/" + (re.sub(r"[^A-Za-z0-9_-]+", "_", demo.bag.stem) or "demo")
        name, n = base, 1
        while name in self._taken:
            n += 1
            name = f"{base}_{n}"
        self._taken.add(name)
        return name

    def add(self, demo: Demo, rows: Sequence[ScoredStep], labels: np.ndarray | None = None) -> str:
        """Log one demo with its scored rows (and stage labels); returns its entity path."""
        if labels is not None:
            labels = np.asarray(labels)
            if labels.shape != (demo.length,):
                raise ValueError(f"{demo.bag}: {labels.size} stage labels for {demo.length} frames")
        log = self._log
        root = self.entity(demo)
        stamps = np.asarray(demo.stamps_ns, dtype=np.int64)
        images = self._colour_frames(demo) if self.frames else {}
        for t, flow in enumerate(demo.flows):
            log.at_step(t, int(stamps[t]))
            image = images.get(int(stamps[t]))
            if image is not None:
                log.image(f"{root}/camera/rgb", image, self.jpeg_quality)
                self.frames_logged += 1
            log.points(f"{root}/flow/points", flow)
        if rows:
            steps = np.array([r.step for r in rows], dtype=np.int64)
            for name, values in (("potential", [r.potential for r in rows]), ("stage", [r.stage for r in rows]),
                                 ("milestone", [r.milestone for r in rows]), ("shaped", [r.reward for r in rows])):
                log.series(f"{root}/reward/{name}", steps, np.asarray(values, dtype=np.float64), stamps[steps])
        every = np.arange(demo.length, dtype=np.int64)
        if labels is not None:
            log.series(f"{root}/labels/stage", every, labels, stamps)
        if demo.oracle_stages is not None:
            log.series(f"{root}/oracle/stage", every, demo.oracle_stages, stamps)
        if demo.oracle_progress is not None:
            log.series(f"{root}/oracle/progress", every, demo.oracle_progress, stamps)
        return root

    def _colour_frames(self, demo: Demo) -> dict[int, np.ndarray]:
        """Header stamp → RGB of the bag's colour frames at the demo's stamps; empty when it has none."""
        from flora.bags import BagError, BagReader
        from flora.robot.topics import CameraTopics
        from flora_msgs_py.sensors import image_from_msg

        topic = CameraTopics().color
        wanted = {int(s) for s in demo.stamps_ns}
        out: dict[int, np.ndarray] = {}
        try:
            reader = BagReader(demo.bag)
            if topic not in reader.topics():
                return out
            for m in reader.messages([topic]):
                if m.stamp_ns in wanted:
                    out[m.stamp_ns] = image_from_msg(m.msg)
        except (BagError, OSError):
            return {}  # the flow came from somewhere: frames are an extra, never a reason to fail
        return out

    def close(self) -> None:
        self._log.close()

    def __enter__(self) -> DemoRecording:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
