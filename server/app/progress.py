# progress.py: progress of long operations (uploads, data set loads, the pool's start), for GET /progress.
from __future__ import annotations

import time
import uuid
from collections import OrderedDict
from typing import Literal

from app.models import ProgressInfo

Kind = Literal["upload", "load", "pool_start"]
MAX_TASKS = 100  # finished tasks beyond this are forgotten, oldest first


class ProgressTask:
    """Handle of one operation; every update is visible through the tracker at once."""

    def __init__(self, tracker: "ProgressTracker", info: ProgressInfo):
        self._tracker = tracker
        self.info = info

    @property
    def id(self) -> str:
        return self.info.id

    def update(self, stage: str, fraction: float | None = None, message: str | None = None) -> None:
        if self.info.state != "running":
            return
        self.info.stage = stage
        self.info.fraction = None if fraction is None else max(0.0, min(1.0, fraction))
        if message is not None:
            self.info.message = message
        self.info.updated_at = time.time()

    def done(self, message: str | None = None) -> None:
        self.update("done", 1.0, message)
        self.info.state = "done"

    def fail(self, message: str) -> None:
        if self.info.state == "running":
            self.info.state = "failed"
            self.info.message = message
            self.info.updated_at = time.time()


class ProgressTracker:
    """The recent operations, newest last; bounded."""

    def __init__(self, max_tasks: int = MAX_TASKS):
        self._tasks: OrderedDict[str, ProgressTask] = OrderedDict()
        self._max = max_tasks

    def start(self, kind: Kind, label: str, stage: str = "starting", fraction: float | None = 0.0,
              task_id: str | None = None) -> ProgressTask:
        """A new running task; `task_id` (checked by the caller, unused so far) lets a client poll an id it chose."""
        now = time.time()
        if task_id is None or task_id in self._tasks:
            task_id = uuid.uuid4().hex[:12]
        info = ProgressInfo(id=task_id, kind=kind, label=label, state="running", stage=stage,
                            fraction=fraction, started_at=now, updated_at=now)
        task = ProgressTask(self, info)
        self._tasks[info.id] = task
        while len(self._tasks) > self._max:
            oldest = next((k for k, t in self._tasks.items() if t.info.state != "running"), None)
            if oldest is None:
                break
            del self._tasks[oldest]
        return task

    def task(self, task_id: str) -> ProgressTask | None:
        return self._tasks.get(task_id)

    def get(self, task_id: str) -> ProgressInfo | None:
        task = self._tasks.get(task_id)
        return task.info if task else None

    def list(self, running_only: bool = False) -> list[ProgressInfo]:
        return [t.info for t in self._tasks.values() if not running_only or t.info.state == "running"]
