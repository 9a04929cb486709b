"""Helpers shared by several test files: polling for a condition, a checkpointable model holder."""

from __future__ import annotations

import time


def wait_until(predicate, timeout: float, what: str, poll: float = 0.02):
    """The first truthy value of `predicate()` within `timeout` seconds, else AssertionError."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(poll)
    raise AssertionError(f"timed out after {timeout} s waiting for {what}")


class Holder:
    """The smallest learner `learning.checkpoint.save_checkpoint` accepts: a model, no optimiser."""

    def __init__(self, model):
        self.model = model

    def state_dict(self):
        return {"model": self.model.state_dict(), "optimizer": None, "iteration": 0,
                "learning_rate": 0.0}
