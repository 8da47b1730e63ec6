"""`--backbone lerobot`: any policy saved by LeRobot, loaded through LeRobot's own API.

`folder` checks a saved policy folder before any worker starts (one line, exit 2, for what cannot load); `policy`
is the Backbone (frames and state in LeRobot's keys, its action queue, batching across served clients).
"""

from harness.plugins.lerobot.policy import LeRobotParams, LeRobotPolicy

__all__ = ["LeRobotParams", "LeRobotPolicy"]
