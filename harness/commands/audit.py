"""`rcrm-harness audit RUN_DIR`: check every repair the guard made against what the record holds and against the
guard's own stated rule.

For RCRM-Guard: every accepted chunk repair's risk rho before and after is recomputed from the record's evidence
(the received and executed chunks, the history and context the guard used) with the run's calibration and models,
each checked by digest, and compared with the guard's log; the executed trajectory the evidence implies must be the
one the episode loop recorded; and the log must keep the rule: every repair lowered rho by at least
`risk_threshold`, within the cost bound C_max (`max_queries_step`, `max_queries_episode`). The guard supplies the
check (`Guard.auditor`); this command applies it to every guarded record with the options the run used. Exit 0
when every repair holds, 1 when one does not (each is listed with its step and field), 2 when the run cannot be
audited (no guard, a guard that keeps no auditable log, or a calibration or model file that is gone).
"""

from __future__ import annotations

import argparse

from harness.errors import UsageError

SHOWN = 20


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("audit", help="check every guard repair in a run against the guard's own rule",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("run", metavar="RUN_DIR")
    p.set_defaults(handler=main)


def main(args: argparse.Namespace) -> int:
    from pathlib import Path

    from harness.pipeline.config import resolve
    from harness.interfaces.registry import build_registry
    from harness.report import RunDirError, load_run
    from harness.api.session import load_resume_config

    try:
        run = load_run(args.run, with_summary=False)
    except RunDirError as exc:
        raise UsageError(str(exc)) from None
    config, _ = load_resume_config(Path(args.run))
    if config.guard is None:
        raise UsageError(f"{args.run}: an unguarded run has no repairs to audit (run it with --guard on)")
    resolved = resolve(config, build_registry(config.plugins))
    guard_cls, params = resolved.guard_entry.cls, resolved.guard_params
    check = guard_cls.auditor(params, config.calibration)
    guarded = [r for r in run.records if r.arm == "guarded"]
    problems: list[str] = []
    repairs = 0
    for r in guarded:
        found = check(r)
        if found is None:
            raise UsageError(f"{args.run}: guard {config.guard} keeps no decision log that could be audited")
        repairs += len((r.guard_report or {}).get("repairs") or [])
        problems += [f"task {r.task_id} init {r.init_index} ({r.stress_id}): {p}" for p in found]
    if problems:
        print(f"audit FAILED: {len(problems)} problem(s) in {len(guarded)} guarded episodes, {repairs} repairs:")
        for line in problems[:SHOWN]:
            print(f"  {line}")
        if len(problems) > SHOWN:
            print(f"  ... and {len(problems) - SHOWN} more")
        _print_summary(check)
        return 1
    print(f"audit OK: {repairs} repairs in {len(guarded)} guarded episodes, each within the guard's rule "
          f"({guard_cls.name} {guard_cls.version})")
    _print_summary(check)
    return 0


def _print_summary(check: object) -> None:
    """The guard's own line on what its check covered (`summary()`, when its auditor has one)."""
    summary = getattr(check, "summary", None)
    if callable(summary):
        print(f"  {summary()}")
