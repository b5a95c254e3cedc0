"""Task specs: everything task-specific the reward learner knows, in one YAML file per task.

A spec names the task, describes it in a sentence or two, lists the RoIs the flow provides and
the ordered subtasks (stages). Nothing task-specific lives in code: a new task is a new spec.
The specs of the simulated tasks ship in ``flora/learning/tasks/<task>.yaml``::

    task: box_open
    description: Grasp the handle of the box's hinged lid and rotate the lid open.
    rois: [gripper, object, target]     # object = the lid with its handle, target = the box body
    subtasks:
      - {name: reach_handle, description: move the open gripper to the lid's handle}
      - {name: grasp, description: close the gripper on the handle}
      - {name: open_lid, description: rotate the lid up about its hinge past the open angle}
"""

from __future__ import annotations

from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

import yaml


class TaskSpecError(ValueError):
    """A spec file that cannot be used, with the file and the problem in the message."""


@dataclass(frozen=True)
class Subtask:
    name: str
    description: str = ""


@dataclass(frozen=True)
class TaskSpec:
    task: str
    description: str
    rois: tuple[str, ...]
    subtasks: tuple[Subtask, ...]

    @property
    def num_stages(self) -> int:
        return len(self.subtasks)

    @staticmethod
    def from_dict(data: Any, source: str = "<spec>") -> TaskSpec:
        if not isinstance(data, dict):
            raise TaskSpecError(f"{source}: a task spec is a mapping with task, description, rois, subtasks")
        missing = [k for k in ("task", "description", "rois", "subtasks") if k not in data]
        if missing:
            raise TaskSpecError(f"{source}: missing {', '.join(missing)}")
        rois = data["rois"]
        if not isinstance(rois, list) or not rois or not all(isinstance(r, str) and r for r in rois):
            raise TaskSpecError(f"{source}: rois must be a non-empty list of names")
        if len(set(rois)) != len(rois):
            raise TaskSpecError(f"{source}: duplicate RoI names in {rois}")
        raw_subtasks = data["subtasks"]
        if not isinstance(raw_subtasks, list) or not raw_subtasks:
            raise TaskSpecError(f"{source}: subtasks must be a non-empty ordered list")
        subtasks = []
        for i, item in enumerate(raw_subtasks):
            if isinstance(item, str):
                item = {"name": item}
            if not isinstance(item, dict) or not isinstance(item.get("name"), str) or not item["name"]:
                raise TaskSpecError(f"{source}: subtask #{i} needs a name")
            subtasks.append(Subtask(item["name"], str(item.get("description", ""))))
        if len({s.name for s in subtasks}) != len(subtasks):
            raise TaskSpecError(f"{source}: duplicate subtask names")
        return TaskSpec(str(data["task"]), str(data["description"]).strip(), tuple(rois), tuple(subtasks))

    @staticmethod
    def load(path: str | Path) -> TaskSpec:
        path = Path(path)
        try:
            data = yaml.safe_load(path.read_text())
        except (OSError, yaml.YAMLError) as exc:
            raise TaskSpecError(f"{path}: cannot read task spec: {exc}") from exc
        return TaskSpec.from_dict(data, str(path))

    @staticmethod
    def builtin(task: str) -> TaskSpec:
        """The shipped spec of a simulated task (``flora/learning/tasks/<task>.yaml``)."""
        path = resources.files("flora.learning") / "tasks" / f"{task}.yaml"
        if not path.is_file():
            known = sorted(p.name.removesuffix(".yaml") for p in (resources.files("flora.learning") / "tasks").iterdir()
                           if p.name.endswith(".yaml"))
            raise TaskSpecError(f"no built-in task spec {task!r}; built-in: {', '.join(known)}")
        return TaskSpec.load(Path(str(path)))

    def describe(self) -> str:
        """The spec as text for a prompt."""
        lines = [f"Task: {self.task}", f"Description: {self.description}", f"RoIs: {', '.join(self.rois)}",
                 "Subtasks (stage index: name — description):"]
        lines += [f"  {i}: {s.name} — {s.description}" for i, s in enumerate(self.subtasks)]
        return "\n".join(lines)
