"""Runs a run's plan: chooses the executor (`harness.executors`) for the config.

The plan itself (episodes, order, what is pending, final records) is `harness.plan`; the scheduling (dispatch,
retries, timeouts, crash records) is `harness.executors.scheduler`, shared by every executor.
"""

from __future__ import annotations

from harness.executors import RunAborted, make_executor
# Kept importable from here: scripts and plugins written against earlier versions read final records this way.
from harness.plan import final_records

__all__ = ["RunAborted", "final_records", "make_executor"]
