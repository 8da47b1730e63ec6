"""`rcrm-harness audit RUN_DIR`: check that every repair the guard made kept the guard's own stated rule.

For RCRM-Guard: every accepted chunk repair lowered the risk rho (the failure predictor's calibrated probability
when one is loaded) by at least `risk_threshold`, within the cost bound C_max (`max_queries_step`,
`max_queries_episode`). The guard states the rule (`Guard.audit`); this command applies it to every guarded record
with the options the run used. Exit 0 when every repair holds, 1 when one does not (each is listed), 2 when the run
cannot be audited (no guard, or a guard that keeps no auditable log).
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
    guarded = [r for r in run.records if r.arm == "guarded"]
    problems: list[str] = []
    repairs = 0
    for r in guarded:
        found = guard_cls.audit(r.guard_report or {}, params)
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
        return 1
    print(f"audit OK: {repairs} repairs in {len(guarded)} guarded episodes, each within the guard's rule "
          f"({guard_cls.name} {guard_cls.version})")
    return 0
