"""An episode record with sensible fields, for tests that need one to change."""

from __future__ import annotations

from harness.results.records import EpisodeRecord


def make_record(**changes) -> EpisodeRecord:
    base = dict(
        run_id="r", suite="libero_spatial", task_id=0, task_name="t", instruction="do it", original_instruction="do it",
        init_index=3, seed=0, arm="unguarded", guard=None, backbone="zero", backbone_version="1.0", privileged=False,
        stress_id="none", success=False, steps=220, max_steps=220, wait_steps=10, policy_queries=220,
        backbone_queries=220, wall_s=1.5, backbone_s=0.01, error=None, pair_key="libero_spatial|t0|i3|s0|none",
        actions_digest="abc", stress=[{"name": "x", "events": {"flipped": 2}}],
    )
    base.update(changes)
    return EpisodeRecord(**base)
