"""A run from values: `RunValues` holds what the run options of every command that runs episodes hold (`run`,
`calibrate`, `demos`, a plugin's `rest`), typed; `build_run` checks them and returns the `RunConfig` and the registry
it was resolved against. Commands call this, never each other's argv:

    config, registry = build_run(RunValues(suite="spatial", tasks="0-9", init="0-1", stress="action-noise",
                                           severity="3", guard="on"))
    execute(["run", ...], config, registry, Path("results/mine"), resume=False)

Bad values raise `UsageError` naming the option and the fix, before anything is written.
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Sequence
from dataclasses import dataclass

from harness.errors import UsageError
from harness.infra.init_source import is_fresh_spec, parse_fresh
from harness.interfaces.params import split_assignments
from harness.interfaces.registry import Registry, build_registry
from harness.pipeline.config import RunConfig, guard_name, parse_index_list, stress_conditions
from harness.pipeline.shared_model import plan_workers


# The values that reach RunConfig as they are: how episodes run and what they keep.
AS_GIVEN = ("seed", "max_steps", "episode_timeout", "retries", "action_bounds", "render", "save_trajectories",
            "video", "demo_frames", "executor", "address", "model_copies", "only_arm")


@dataclass(frozen=True)
class RunValues:
    """A run as its options name it (`--backbone-opt` is `backbone_opts`, `--plugin` is `plugins`). Index lists and
    severities are the text the options take (`tasks="0,3,5-9"`, `init="fresh:10@3"`, `severity="1-5"`); None means
    the option's default."""

    suite: str | None
    tasks: str | None = None
    init: str | None = None
    episodes: int | None = None
    backbone: str = "scripted"
    backbone_opts: Sequence[str] = ()
    stress: str = "none"
    severity: str | None = None
    stress_opts: Sequence[str] = ()
    guard: str = "off"
    guard_opts: Sequence[str] = ()
    calibration: str | None = None
    only_arm: str | None = None
    seed: int = 0
    max_steps: int | None = None
    workers: int | None = None
    model_copies: str = "auto"
    episode_timeout: float | None = None
    retries: int = 1
    action_bounds: str = "pass"
    render: str = "on-demand"
    save_trajectories: bool = False
    video: int = 0
    demo_frames: int | None = None
    plugins: Sequence[str] = ()
    executor: str = "local"
    address: str | None = None

    def but(self, **changes) -> RunValues:
        """These values with some replaced (what a command fixes for the run it makes)."""
        return dataclasses.replace(self, **changes)


def build_run(values: RunValues, registry: Registry | None = None) -> tuple[RunConfig, Registry]:
    registry = registry if registry is not None else plugin_registry(values.plugins)
    if not values.suite:
        raise UsageError("--suite is required (e.g. --suite spatial; `rcrm-harness list` shows all suites)")
    suite_entry = registry.get("suite", values.suite)
    tasks, inits, init_source, init_seed = episodes_of(values, suite_entry.cls())
    check_execution(values)
    conditions = stress_conditions(
        values.stress, values.severity, split_assignments(list(values.stress_opts), flag="--stress-opt"), registry
    )
    guard = guard_of(values, registry)
    backbone_opts = tuple(sorted(split_assignments(list(values.backbone_opts), flag="--backbone-opt").items()))
    guard_opts = tuple(sorted(split_assignments(list(values.guard_opts), flag="--guard-opt").items()))
    config = RunConfig(
        suite=suite_entry.name,
        tasks=tuple(tasks),
        inits=tuple(inits),
        backbone=values.backbone,
        backbone_opts=backbone_opts,
        conditions=conditions,
        guard=guard,
        guard_opts=guard_opts,
        calibration=calibration_for(values.calibration, values.backbone, backbone_opts, suite_entry.name, guard,
                                    dict(guard_opts), registry),
        workers=0 if values.workers is None else values.workers,  # settled by plan_workers below
        plugins=tuple(values.plugins),
        init_source=init_source,
        init_seed=init_seed,
        **{name: getattr(values, name) for name in AS_GIVEN},
    )
    return plan_workers(config, registry, values.workers), registry


def plugin_registry(plugins: Sequence[str]) -> Registry:
    """The registry with `--plugin` modules; a plugin the user named that failed to load is refused: running
    without it would be a different experiment."""
    registry = build_registry(tuple(plugins))
    named = set(plugins)
    for status in registry.broken():
        if status.name in named:
            raise UsageError(status.line())
    return registry


def episodes_of(values: RunValues, suite) -> tuple[list[int], list[int], str, int | None]:
    """Tasks and init states: (tasks, inits, init source, fresh placements' seed)."""
    n_tasks = suite.task_count()
    tasks = parse_index_list(values.tasks, what="tasks", upper=n_tasks) if values.tasks else list(range(n_tasks))
    per_task = suite.init_states_per_task
    if is_fresh_spec(values.init):
        if not suite.fresh_placements:
            raise UsageError(f"--init {values.init}: suite {suite.name} cannot sample fresh placements; give indices")
        count, init_seed = parse_fresh(values.init)
        return tasks, list(range(count)), "fresh", init_seed
    if values.episodes is not None:
        if not 1 <= values.episodes <= per_task:
            raise UsageError(f"--episodes {values.episodes}: must be in 1..{per_task} (each task has {per_task} init "
                             "states)")
        return tasks, list(range(values.episodes)), "official", None
    if values.init:
        return tasks, parse_index_list(values.init, what="init", upper=per_task), "official", None
    return tasks, list(range(per_task)), "official", None


def check_execution(values: RunValues) -> None:
    """The counts and limits of how episodes run."""
    if values.workers is not None and values.workers < 0:
        raise UsageError(f"--workers {values.workers}: must be >= 0")
    if values.retries < 0:
        raise UsageError(f"--retries {values.retries}: must be >= 0")
    if values.episode_timeout is not None and values.episode_timeout <= 0:
        raise UsageError(f"--episode-timeout {values.episode_timeout}: must be > 0")
    if values.max_steps is not None and values.max_steps < 1:
        raise UsageError(f"--max-steps {values.max_steps}: must be >= 1")
    if values.video < 0:
        raise UsageError(f"--video {values.video}: must be >= 0")
    if values.demo_frames is not None:
        from harness.infra.frames import check_resize

        try:
            check_resize(values.demo_frames)
        except ValueError as exc:
            raise UsageError(f"--demo-frames {values.demo_frames}: {str(exc).split(': ', 1)[1]}") from None
    if values.address and values.executor != "ray":
        raise UsageError("--address needs --executor ray")


def guard_of(values: RunValues, registry: Registry) -> str | None:
    """The guard's name (None for `--guard off`), with what only makes sense beside a guard checked."""
    guard = guard_name(values.guard, registry)
    if values.calibration not in (None, "none") and not (guard and registry.get("guard", guard).cls.uses_calibration):
        raise UsageError(f"--calibration {values.calibration}: " + (
            f"guard {guard} does not use a calibration file; drop --calibration" if guard else
            "there is no guard to calibrate (--guard off); add --guard on, or drop --calibration"))
    if values.only_arm and guard is None:
        raise UsageError(f"--only-arm {values.only_arm} needs a guard: add --guard on (or a guard name)")
    return guard


def calibration_for(choice: str | None, backbone: str, backbone_opts: tuple, suite: str, guard: str | None,
                    guard_opts: dict[str, str], registry: Registry) -> str | None:
    """`--calibration FILE`, `none`, or (not given) the guard's default for this backbone and suite, if any."""
    if choice == "none":
        return None
    if choice:
        return os.path.abspath(choice)
    if guard is None:
        return None
    cls = registry.get("guard", guard).cls
    return cls.default_calibration(guard_opts, backbone, backbone_opts, suite) if cls.uses_calibration else None
