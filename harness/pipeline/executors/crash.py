"""The record of an episode whose worker never reported back: it died, or was killed at its timeout."""

from __future__ import annotations

from harness.pipeline.config import Resolved, RunConfig, resolve
from harness.infra.init_source import init_key
from harness.pipeline.plan import EpisodeSpec
from harness.results.records import EpisodeRecord
from harness.interfaces.registry import build_registry
from harness.pipeline.worker import build_record, calibration_episodes, failed_outcome


class CrashRecords:
    """Makes crash records for one run; resolves the run's extensions on the first crash (most runs have none)."""

    def __init__(self, config: RunConfig, run_id: str) -> None:
        self.config = config
        self.run_id = run_id
        self._resolved: Resolved | None = None

    def make(self, spec: EpisodeSpec, kind: str, message: str, backbone_privileged: bool) -> EpisodeRecord:
        """`backbone_privileged`: what the backbone's spec says, as a worker reported it when it started."""
        config = self.config
        if self._resolved is None:
            self._resolved = resolve(config, build_registry(config.plugins))
        resolved = self._resolved
        suite = resolved.suite_entry.cls()
        task = suite.task(spec.task_id)
        guard = None
        privileged = backbone_privileged
        if spec.arm == "guarded" and resolved.guard_entry is not None:
            guard = resolved.guard_entry.cls.record_label(resolved.guard_params)
            privileged = privileged or bool(resolved.guard_entry.cls.privileged)
        return build_record(
            config=config,
            run_id=self.run_id,
            suite_name=suite.name,
            max_steps=config.max_steps if config.max_steps is not None else suite.max_steps,
            spec=spec,
            task_name=task.name,
            instruction=task.instruction,
            outcome=failed_outcome(kind, message, "worker", 0.0),
            backbone_name=resolved.backbone_entry.name,
            backbone_version=resolved.backbone_entry.cls.version,
            privileged=privileged,
            guard=guard,
            calibration_overlap=init_key(suite.name, spec.task_id, config.init_source, spec.init_index,
                                         config.init_seed) in calibration_episodes(resolved),
            backbone_facts=resolved.backbone_entry.cls.suite_facts(resolved.backbone_params, suite.name),
        )
