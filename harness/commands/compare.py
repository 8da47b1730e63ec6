"""`rcrm-harness compare RUN_A RUN_B`: pair two runs' episodes by pair key and test the difference (B - A).

"The same protocol" means every episode of one run has a partner in the other that faced the same world: the
same suite, task and init-state lists, seed, step budget, backbone (name, version, options), stress conditions
with their parameters, action-bounds policy, and LIBERO/robosuite/MuJoCo versions. Only what is being compared
may differ: the guard (`guard`, `guard_version`, `guard_opts`) and its `calibration` file. Runs whose protocols
differ in anything else are refused with one line naming the differences (exit 2): their pairs would not
isolate the guard.

By default each run contributes its guarded arm (its unguarded arm when it has none); `--arm-a`/`--arm-b` choose.
When both runs have an unguarded arm, those must agree episode by episode (an A/A check of the pairing): the
command says how many pairs differ.
"""

from __future__ import annotations

import argparse
import json
from typing import Any

from harness.errors import UsageError
from harness.manifest import protocol_differences
from harness.rng import keyed_generator
from harness.stats import (
    DEFAULT_RESAMPLES,
    UnpairedError,
    align_pairs,
    discordance,
    holm,
    mcnemar_exact,
    paired_bootstrap,
    wilson,
)

# Protocol keys that may differ between compared runs: they describe the guard, the thing under comparison.
COMPARED_KEYS = ("guard", "guard_version", "guard_opts", "calibration")
COMPARE_KEY = "rcrm-harness/compare/paired-bootstrap"


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("compare", help="pair two runs by pair key and test B - A", description=__doc__)
    p.add_argument("run_a", metavar="RUN_A")
    p.add_argument("run_b", metavar="RUN_B")
    p.add_argument("--arm-a", choices=("unguarded", "guarded"), help="arm of RUN_A (default: guarded if present)")
    p.add_argument("--arm-b", choices=("unguarded", "guarded"), help="arm of RUN_B (default: guarded if present)")
    p.add_argument("--resamples", type=int, default=DEFAULT_RESAMPLES, help="bootstrap resamples (default 10,000)")
    p.add_argument("--json", metavar="PATH", help="also write the comparison as JSON")
    p.set_defaults(handler=main)


def comparable_protocol(protocol: dict[str, Any]) -> dict[str, Any]:
    return {k: v for k, v in protocol.items() if k not in COMPARED_KEYS}


def main(args: argparse.Namespace) -> int:
    from harness.report import RunDirError, load_run

    if args.resamples < 100:
        raise UsageError(f"--resamples {args.resamples}: use at least 100")
    try:
        a, b = load_run(args.run_a, with_summary=False), load_run(args.run_b, with_summary=False)
    except RunDirError as exc:
        raise UsageError(str(exc)) from None
    diffs = protocol_differences(comparable_protocol(a.protocol), comparable_protocol(b.protocol))
    if diffs:
        raise UsageError(f"cannot compare {a.run_id} and {b.run_id}: the protocol differs ({'; '.join(diffs)})")
    arm_a = _arm(args.arm_a, a.records, "--arm-a")
    arm_b = _arm(args.arm_b, b.records, "--arm-b")
    result = compare(a.records, b.records, arm_a, arm_b, n_resamples=args.resamples)
    result.update({"run_a": a.run_id, "run_b": b.run_id})
    print(f"compare B={b.run_id} ({arm_b}, guard {b.protocol.get('guard')}) against "
          f"A={a.run_id} ({arm_a}, guard {a.protocol.get('guard')}): difference B - A, paired by pair key")
    for sid, c in result["conditions"].items():
        boot, mc = c["bootstrap"], c["mcnemar"]
        print(f"  {sid}: A {c['a']['successes']}/{c['a']['n']}, B {c['b']['successes']}/{c['b']['n']}, "
              f"B - A {boot['difference']:+.4f} 95% {boot['interval_method']} [{boot['interval'][0]:+.4f}, "
              f"{boot['interval'][1]:+.4f}], discordant B-only {c['b_only']} A-only {c['a_only']}, "
              f"McNemar p {mc['p_two_sided']:.3g} (Holm {mc['p_holm']:.3g})")
    aa = result.get("unguarded_agreement")
    if aa is not None:
        print(f"  A/A: the unguarded arms differ in {aa['success_differs']} of {aa['pairs']} pairs' success and "
              f"{aa['digest_differs']} pairs' executed actions")
    if args.json:
        from harness.records import write_json_atomic

        write_json_atomic(args.json, result)
    return 0


def compare(records_a: list, records_b: list, arm_a: str, arm_b: str, *, n_resamples: int = DEFAULT_RESAMPLES) -> dict:
    """B - A per stress condition, paired by pair key (a missing partner is a `UsageError`)."""
    out: dict[str, Any] = {"arm_a": arm_a, "arm_b": arm_b, "conditions": {}}
    conditions = list(dict.fromkeys([r.stress_id for r in records_a] + [r.stress_id for r in records_b]))
    for sid in conditions:
        ra = {r.pair_key: r for r in records_a if r.stress_id == sid and r.arm == arm_a}
        rb = {r.pair_key: r for r in records_b if r.stress_id == sid and r.arm == arm_b}
        try:
            _keys, sa, sb, strata = align_pairs({k: r.success for k, r in ra.items()},
                                                {k: r.success for k, r in rb.items()},
                                                {k: r.task_id for k, r in {**ra, **rb}.items()})
        except UnpairedError as exc:
            raise UsageError(f"cannot pair condition {sid}: {str(exc).replace('unguarded', 'A').replace('guarded', 'B')}"
                             "; resume the incomplete run") from None
        d = discordance(sa, sb)
        boot = paired_bootstrap(sa, sb, strata, keyed_generator(COMPARE_KEY, sid), n_resamples=n_resamples)
        out["conditions"][sid] = {
            "pairs": d.pairs,
            "a": wilson(int(sa.sum()), len(sa)).as_dict(),
            "b": wilson(int(sb.sum()), len(sb)).as_dict(),
            "both_succeed": d.both_succeed, "b_only": d.guarded_only, "a_only": d.unguarded_only, "neither": d.neither,
            "mcnemar": mcnemar_exact(d.guarded_only, d.unguarded_only).as_dict(),
            "bootstrap": boot.as_dict(),
        }
    family = list(out["conditions"])
    for sid, p in zip(family, holm([out["conditions"][s]["mcnemar"]["p_two_sided"] for s in family])):
        out["conditions"][sid]["mcnemar"]["p_holm"] = p
    ua = {r.pair_key: r for r in records_a if r.arm == "unguarded"}
    ub = {r.pair_key: r for r in records_b if r.arm == "unguarded"}
    if ua and ub:
        keys = sorted(set(ua) & set(ub))
        out["unguarded_agreement"] = {
            "pairs": len(keys),
            "success_differs": sum(ua[k].success != ub[k].success for k in keys),
            "digest_differs": sum(ua[k].actions_digest != ub[k].actions_digest for k in keys),
        }
    return json.loads(json.dumps(out))


def _arm(choice: str | None, records: list, flag: str) -> str:
    arms = {r.arm for r in records}
    if choice is None:
        return "guarded" if "guarded" in arms else "unguarded"
    if choice not in arms:
        raise UsageError(f"{flag} {choice}: that run has no {choice} arm (it has: {', '.join(sorted(arms))})")
    return choice
