"""A scripted episode that fails without an error still says why in its record: `backbone_report` names the goal
atom the expert was working on and its skill's phase when the step budget ran out (real simulator, LIBERO-Goal's
"open the top drawer and put the bowl inside", cut to 40 steps: the hand is still on its way to the handle)."""

from __future__ import annotations

from harness.pipeline.config import RunConfig
from harness.pipeline.worker import EpisodeRunner, EpisodeSpec

GOAL_TOP_DRAWER_AND_BOWL = 3


def test_a_failed_episode_reports_its_subgoal_and_phase():
    config = RunConfig(suite="goal", tasks=(GOAL_TOP_DRAWER_AND_BOWL,), inits=(0,), backbone="scripted", max_steps=40)
    runner = EpisodeRunner(config, run_id="test-scripted-report", run_dir=None)
    try:
        rec = runner.run(EpisodeSpec(index=0, task_id=GOAL_TOP_DRAWER_AND_BOWL, init_index=0, arm="unguarded",
                                     stress_id="none"))
    finally:
        runner.close()
    assert rec.success is False and rec.error is None and rec.steps == 40
    report = rec.backbone_report
    assert report is not None
    # The `in` needs the drawer open first (order.py), and 40 steps do not get the hand to the handle.
    assert report["subgoal"] == "(open wooden_cabinet_1_top_region)"
    assert report["phase"] == "approach"
    assert report["held"] == []
