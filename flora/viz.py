"""Rerun logging of frames, RoIs and tracked points: the one place the project talks to rerun.

A :class:`RerunLog` writes one ``.rrd`` file (``rerun <file>`` opens it; no viewer is spawned),
on a ``stamp`` timeline that is the camera frame's header stamp, so recordings from several
processes (camera, roi, tracker) line up when opened together. Entities:

* ``camera/rgb``, ``camera/depth`` — the synchronised frame (depth in metres);
* ``camera/rois`` — relocated RoI boxes with their names, scores and methods as labels;
* ``flow/points`` — the tracked points in the canonical frame (one class id per RoI), visible
  points only, plus ``camera/points`` — their pixels in the colour image when known.

Offline recordings of many episodes (``flora learn --rerun``, ``flora reward score --rerun``) log
under an entity path per episode with :meth:`RerunLog.at_step`, :meth:`RerunLog.series`,
:meth:`RerunLog.image` and :meth:`RerunLog.points`, on a ``step`` timeline beside ``stamp``.

Logging is best-effort by design: it must never stop the pipeline, so callers log and go on.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import numpy as np

from flora.flow.motion_flow import MotionFlow
from flora.flow.relocate import RoiLocation


class RerunLog:
    """One recording stream saved to ``path`` (a new file; its directory is created)."""

    def __init__(self, path: str | Path, application_id: str = "flora") -> None:
        import rerun as rr

        self._rr = rr
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._rec = rr.RecordingStream(application_id)
        self._rec.save(str(self.path))
        self._annotated: set[str] = set()  # entities whose RoI names were logged (see points)

    def _at(self, stamp_ns: int) -> None:
        self._rec.set_time("stamp", timestamp=np.datetime64(int(stamp_ns), "ns"))

    def frame(self, stamp_ns: int, rgb: np.ndarray, depth: np.ndarray | None = None) -> None:
        rr = self._rr
        self._at(stamp_ns)
        self._rec.log("camera/rgb", rr.Image(np.asarray(rgb)))
        if depth is not None:
            d = np.asarray(depth)
            self._rec.log("camera/depth", rr.DepthImage(d, meter=1000.0 if d.dtype == np.uint16 else 1.0))

    def rois(self, stamp_ns: int, rois: Mapping[str, RoiLocation]) -> None:
        rr = self._rr
        self._at(stamp_ns)
        boxes = np.array([[r.box.x, r.box.y, r.box.w, r.box.h] for r in rois.values()], dtype=np.float32)
        labels = [f"{n} ({r.method}, {r.confidence:.2f})" for n, r in rois.items()]
        self._rec.log("camera/rois", rr.Boxes2D(array=boxes.reshape(-1, 4), array_format=rr.Box2DFormat.XYWH,
                                                labels=labels, class_ids=list(range(len(labels)))))

    def flow(self, stamp_ns: int, flow: MotionFlow, pixels: np.ndarray | None = None) -> None:
        rr = self._rr
        self._at(stamp_ns)
        class_ids = np.repeat(np.arange(len(flow.names)), np.asarray(flow.counts, dtype=np.int64))
        visible = np.asarray(flow.visible, dtype=bool)
        self._rec.log("flow/points", rr.Points3D(np.asarray(flow.points)[visible], class_ids=class_ids[visible]))
        if pixels is not None:
            self._rec.log("camera/points", rr.Points2D(np.asarray(pixels)[visible], class_ids=class_ids[visible],
                                                       radii=1.5))

    # -- per-entity logging on a ``step`` timeline (offline recordings of many demos, e.g. flora learn) --

    def at_step(self, step: int, stamp_ns: int | None = None) -> None:
        """Put what is logged next at ``step`` on the ``step`` timeline (and at ``stamp_ns`` on ``stamp``)."""
        self._rec.set_time("step", sequence=int(step))
        if stamp_ns is not None:
            self._at(stamp_ns)

    def series(self, entity: str, steps: np.ndarray, values: np.ndarray, stamps_ns: np.ndarray | None = None) -> None:
        """A whole scalar time series in one call: ``values[i]`` at ``steps[i]`` (and ``stamps_ns[i]``)."""
        rr = self._rr
        indexes = [rr.TimeColumn("step", sequence=np.asarray(steps, dtype=np.int64))]
        if stamps_ns is not None:
            stamps = np.asarray(stamps_ns, dtype=np.int64).astype("datetime64[ns]")
            indexes.append(rr.TimeColumn("stamp", timestamp=stamps))
        self._rec.send_columns(entity, indexes=indexes,
                               columns=rr.Scalars.columns(scalars=np.asarray(values, dtype=np.float64)))

    def image(self, entity: str, rgb: np.ndarray, jpeg_quality: int | None = None) -> None:
        """A colour image at the current time; JPEG-compressed when ``jpeg_quality`` is given (smaller files)."""
        image = self._rr.Image(np.asarray(rgb))
        self._rec.log(entity, image.compress(jpeg_quality=jpeg_quality) if jpeg_quality else image)

    def points(self, entity: str, flow: MotionFlow) -> None:
        """The visible tracked points of ``flow`` at the current time, one class id (and colour) per RoI;
        the RoI names are logged once as the entity's annotation context, so the viewer labels them."""
        rr = self._rr
        if entity not in self._annotated:
            self._rec.log(entity, rr.AnnotationContext(list(enumerate(flow.names))), static=True)
            self._annotated.add(entity)
        class_ids = np.repeat(np.arange(len(flow.names)), np.asarray(flow.counts, dtype=np.int64))
        visible = np.asarray(flow.visible, dtype=bool)
        self._rec.log(entity, rr.Points3D(np.asarray(flow.points)[visible], class_ids=class_ids[visible]))

    def close(self) -> None:
        self._rec.flush()
        self._rec.disconnect()


def recorded_entities(path: str | Path) -> dict[str, int]:
    """Entity path → rows logged, for the first recording in an ``.rrd`` file (tests, quick checks)."""
    from rerun.chunk import RrdReader

    rows: dict[str, int] = {}
    for chunk in RrdReader(str(path)).stream():
        name = str(chunk.entity_path)
        if not name.startswith("/__"):
            rows[name] = rows.get(name, 0) + int(chunk.num_rows)
    return rows
