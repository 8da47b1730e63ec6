"""`rcrm-harness compare RUN_A RUN_B`: is B better than A? Paired on the episodes both runs share.

A and B may differ in what is being compared: the backbone (name, version, options such as a checkpoint), the guard
(name, version, options, calibration), the harness version. Episodes are paired by pair key (suite, task, init
state, seed, stress condition); a stress condition pairs only when both runs define it alike (same stressors,
versions, severities and resolved parameters), so a pair's two episodes faced the same stress realisation. Pairs
one run has and the other lacks (other tasks, init states, conditions, an unfinished run) are left out and counted;
a run that holds fewer episodes than it planned (still running, or stopped) is named as unfinished.

Everything else in the protocol changes every pair's world (step budget, wait steps, action-bounds policy,
LIBERO/robosuite/MuJoCo versions). Such a difference is refused with one line that says exactly what differs and
which pairs could still be compared; `--accept KEY` compares them anyway and records the accepted difference.
A condition defined differently in the two runs is left out only with `--comparable-only` (or accepted with
`--accept stress`).

Per condition: both arms' counts, B - A with Tango's score interval (valid at zero discordance), the discordant
pairs, exact McNemar with Holm's adjustment across the compared conditions; on the clean condition the
non-inferiority verdict of B against A (`--margin`, default 2 percentage points). Screen: percentage points (pp);
`--json`: fractions.

By default each run contributes its guarded arm (its unguarded arm when it has none); `--arm-a`/`--arm-b` choose.
When the backbones are the same and both runs have an unguarded arm, those must agree episode by episode (an A/A
check of the pairing): the command says how many pairs differ.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from harness.errors import UsageError
from harness.interfaces.reach import reach_from_records
from harness.results.stats import DEFAULT_MARGIN, holm, mcnemar_exact, non_inferiority, score_interval, wilson

CLEAN = "none"
# What the comparison is about: these may differ, and the output says how.
COMPARED_KEYS = ("backbone", "backbone_version", "backbone_opts", "backbone_facts", "guard", "guard_version",
                 "guard_opts", "calibration")
# Which pairs exist (the pair key holds them): a difference here only changes which pairs the runs share.
SCOPE_KEYS = ("suite", "tasks", "inits", "init_source", "seed", "stress")
# The stressor fields that decide a realisation (not where the class came from).
STRESS_FIELDS = ("name", "version", "channel", "severity", "params")


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("compare", help="B - A on the pairs two runs share (any two backbones, guards, versions)",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("run_a", metavar="RUN_A")
    p.add_argument("run_b", metavar="RUN_B")
    p.add_argument("--arm-a", choices=("unguarded", "guarded"), help="arm of RUN_A (default: guarded if present)")
    p.add_argument("--arm-b", choices=("unguarded", "guarded"), help="arm of RUN_B (default: guarded if present)")
    p.add_argument("--margin", type=float, default=DEFAULT_MARGIN,
                   help=f"non-inferiority margin on the clean condition, a fraction (default {DEFAULT_MARGIN} = "
                        f"{100 * DEFAULT_MARGIN:g} pp)")
    p.add_argument("--accept", action="append", default=[], metavar="KEY",
                   help="compare despite this protocol difference (max_steps, versions, action_bounds, stress, ...; "
                        "repeatable; default: none; recorded in --json)")
    p.add_argument("--comparable-only", action="store_true",
                   help="leave out the conditions the two runs define differently (default: refuse them)")
    p.add_argument("--json", metavar="PATH", help="also write the comparison as JSON (fractions; default: none)")
    p.set_defaults(handler=main)


def main(args: argparse.Namespace) -> int:
    from harness.report import RunDirError, load_run

    if not 0 <= args.margin < 1:
        raise UsageError(f"--margin {args.margin}: must be in [0, 1) (a difference in success rate)")
    try:
        a, b = load_run(args.run_a, with_summary=False), load_run(args.run_b, with_summary=False)
    except RunDirError as exc:
        raise UsageError(str(exc)) from None
    name_a, name_b = str(Path(args.run_a)), str(Path(args.run_b))
    arm_a = _arm(args.arm_a, a.records, "--arm-a")
    arm_b = _arm(args.arm_b, b.records, "--arm-b")
    if not ({r.pair_key for r in a.records if r.arm == arm_a} & {r.pair_key for r in b.records if r.arm == arm_b}):
        raise UsageError(f"cannot compare {name_a} and {name_b}: they share no pair "
                         f"({_scope_reason(a.protocol, b.protocol)}); pairs match on suite, task, init state, seed "
                         "and stress condition")
    plan = plan_comparison(a.manifest, b.manifest, set(args.accept), args.comparable_only, name_a, name_b)
    result = compare(a.records, b.records, arm_a, arm_b, plan["conditions"], margin=args.margin,
                     same_backbone=not any(d.startswith(("backbone", "checkpoint_digest")) for d in plan["compared"]))
    result.update({"run_a": name_a, "run_b": name_b, "differs": plan["compared"], "accepted": plan["accepted"],
                   "left_out_conditions": plan["left_out"],
                   "unfinished": [note for run, name in ((a, name_a), (b, name_b))
                                  if (note := run.unfinished_note(name)) is not None]})
    if result["pairs"] == 0:
        raise UsageError(f"cannot compare {name_a} and {name_b}: every shared pair is in a condition left out "
                         f"({', '.join(plan['left_out'])})")
    for line in text_lines(result, a.protocol, b.protocol, arm_a, arm_b):
        print(line)
    if args.json:
        from harness.results.records import write_json_atomic

        write_json_atomic(args.json, result)
    return 0


# ---------------------------------------------------------------------------------------------------------------
# Protocols


def plan_comparison(ma: dict[str, Any], mb: dict[str, Any], accept: set[str], comparable_only: bool,
                    name_a: str = "A", name_b: str = "B") -> dict[str, Any]:
    """What differs (compared / accepted), which conditions pair; `UsageError` for a difference not asked for."""
    pa, pb = ma.get("protocol", {}), mb.get("protocol", {})
    known = set(pa) | set(pb)
    unknown_accept = sorted(accept - known - {"stress"})
    if unknown_accept:
        raise UsageError(f"--accept {unknown_accept[0]}: not a protocol key (keys: {', '.join(sorted(known))})")
    compared = [d for key in COMPARED_KEYS for d in value_differences(key, pa.get(key), pb.get(key))]
    compared += harness_differences(ma, mb)
    world = [key for key in sorted(known) if key not in COMPARED_KEYS + SCOPE_KEYS and pa.get(key) != pb.get(key)]
    accepted = [d for key in world if key in accept for d in value_differences(key, pa.get(key), pb.get(key))]
    blocking = [d for key in world if key not in accept for d in value_differences(key, pa.get(key), pb.get(key))]
    sa, sb = pa.get("stress", {}), pb.get("stress", {})
    shared = [sid for sid in sa if sid in sb]
    defined_apart = {sid: condition_differences(sid, sa[sid], sb[sid]) for sid in shared
                     if _realisation(sa[sid]) != _realisation(sb[sid])}
    if blocking:
        what = "; ".join(blocking)
        keys = sorted({d.split(":")[0].split(".")[0] for d in blocking})
        raise UsageError(
            f"cannot compare {name_a} and {name_b}: the protocol differs in every pair ({what}), so no pair can be "
            f"compared as it is; --accept {' --accept '.join(keys)} compares the shared pairs anyway (recorded)")
    left_out: dict[str, list[str]] = {}
    if defined_apart and "stress" in accept:
        accepted += [d for diffs in defined_apart.values() for d in diffs]
    elif defined_apart:
        alike = [sid for sid in shared if sid not in defined_apart]
        if not comparable_only:
            what = "; ".join(d for diffs in defined_apart.values() for d in diffs)
            could = (f"the conditions defined alike ({', '.join(alike)}) can be compared with --comparable-only"
                     if alike else "no condition is defined alike")
            raise UsageError(f"cannot compare {name_a} and {name_b}: condition(s) {', '.join(defined_apart)} are "
                             f"defined differently ({what}); {could}; --accept stress compares them anyway")
        left_out = defined_apart
    conditions = [sid for sid in shared if sid not in left_out]
    return {"compared": compared, "accepted": accepted, "left_out": left_out, "conditions": conditions}


def value_differences(key: str, a: Any, b: Any) -> list[str]:
    """`key: A vs B`, one per differing entry of a mapping (so a long value never hides what differs)."""
    if a == b:
        return []
    if isinstance(a, dict) and isinstance(b, dict):
        return [f"{key}.{k}: {a.get(k)!r} vs {b.get(k)!r}" for k in sorted(set(a) | set(b)) if a.get(k) != b.get(k)]
    return [f"{key}: {a!r} vs {b!r}"]


def harness_differences(ma: dict[str, Any], mb: dict[str, Any]) -> list[str]:
    """The harness version and commit, and a loaded checkpoint's digest, when they differ (not protocol keys)."""
    def harness(m: dict[str, Any]) -> str:
        git = m.get("git") or {}
        commit = str(git.get("commit") or "?")[:12]
        return f"{m.get('harness_version')} (git {commit}{', dirty' if git.get('dirty') else ''})"

    def digest(m: dict[str, Any]) -> Any:
        return (((m.get("backbone") or {}).get("loaded") or {}).get("describe") or {}).get("checkpoint_digest")

    out = [f"harness: {harness(ma)} vs {harness(mb)}"] if harness(ma) != harness(mb) else []
    # A digest lands in the manifest when a run ends: one missing is unknown (the run unfinished), not a difference.
    if None not in (digest(ma), digest(mb)) and digest(ma) != digest(mb):
        out.append(f"checkpoint_digest: {digest(ma)!r} vs {digest(mb)!r}")
    return out


def _realisation(stressors: list[dict[str, Any]]) -> list[dict[str, Any]]:
    return [{k: s.get(k) for k in STRESS_FIELDS} for s in stressors]


def condition_differences(sid: str, a: list[dict[str, Any]], b: list[dict[str, Any]]) -> list[str]:
    ra, rb = _realisation(a), _realisation(b)
    if len(ra) != len(rb) or [s["name"] for s in ra] != [s["name"] for s in rb]:
        return [f"stress {sid}: stressors {[s['name'] for s in ra]} vs {[s['name'] for s in rb]}"]
    return [d for x, y in zip(ra, rb) for field in STRESS_FIELDS
            for d in value_differences(f"stress {sid} {x['name']}.{field}", x[field], y[field])]


def _scope_reason(pa: dict[str, Any], pb: dict[str, Any]) -> str:
    """Why two runs share no pair key: a different suite or seed, or disjoint tasks, init states or conditions."""
    diffs = [d for key in ("suite", "init_source", "seed") for d in value_differences(key, pa.get(key), pb.get(key))]
    for key in ("tasks", "inits", "stress"):
        xa, xb = list(pa.get(key) or []), list(pb.get(key) or [])
        if not set(xa) & set(xb):
            diffs.append(f"{key}: {xa} vs {xb}, none in common")
    return "; ".join(diffs) or "no episode of one run has a partner in the other"


# ---------------------------------------------------------------------------------------------------------------
# Statistics


def compare(records_a: list, records_b: list, arm_a: str, arm_b: str, conditions: list[str], *,
            margin: float = DEFAULT_MARGIN, same_backbone: bool = True) -> dict[str, Any]:
    """B - A per condition on the shared pair keys (fractions), with the pairs each run has that the other lacks."""
    out: dict[str, Any] = {"arm_a": arm_a, "arm_b": arm_b, "conditions": {}, "pairs": 0,
                           "only_a": 0, "only_b": 0, "margin": margin}
    for sid in conditions:
        ra = {r.pair_key: r for r in records_a if r.stress_id == sid and r.arm == arm_a}
        rb = {r.pair_key: r for r in records_b if r.stress_id == sid and r.arm == arm_b}
        keys = sorted(set(ra) & set(rb))
        out["only_a"] += len(set(ra) - set(rb))
        out["only_b"] += len(set(rb) - set(ra))
        if not keys:
            continue
        sa = [ra[k].success for k in keys]
        sb = [rb[k].success for k in keys]
        both = sum(x and y for x, y in zip(sa, sb))
        b_only = sum(y and not x for x, y in zip(sa, sb))
        a_only = sum(x and not y for x, y in zip(sa, sb))
        n = len(keys)
        out["pairs"] += n
        out["conditions"][sid] = {
            "pairs": n,
            "a": wilson(sum(sa), n).as_dict(),
            "b": wilson(sum(sb), n).as_dict(),
            "both_succeed": both, "b_only": b_only, "a_only": a_only, "neither": n - both - b_only - a_only,
            "difference": (b_only - a_only) / n,
            "score_interval": {"interval": score_interval(b_only, a_only, n).as_list(), "method": "Tango score",
                               "confidence": 0.95},
            "mcnemar": mcnemar_exact(b_only, a_only).as_dict(),
            "reach_a": reach_from_records(ra[k].stress for k in keys),
            "reach_b": reach_from_records(rb[k].stress for k in keys),
        }
        if sid == CLEAN:
            out["non_inferiority"] = {"condition": CLEAN, **non_inferiority(b_only, a_only, n, margin).as_dict()}
    family = list(out["conditions"])
    for sid, p in zip(family, holm([out["conditions"][s]["mcnemar"]["p_two_sided"] for s in family])):
        out["conditions"][sid]["mcnemar"]["p_holm"] = p
    out["holm_family"] = family
    ua = {r.pair_key: r for r in records_a if r.arm == "unguarded" and r.stress_id in out["conditions"]}
    ub = {r.pair_key: r for r in records_b if r.arm == "unguarded" and r.stress_id in out["conditions"]}
    if same_backbone and ua and ub:
        keys = sorted(set(ua) & set(ub))
        out["unguarded_agreement"] = {
            "pairs": len(keys),
            "success_differs": sum(ua[k].success != ub[k].success for k in keys),
            "digest_differs": sum(ua[k].actions_digest != ub[k].actions_digest for k in keys),
        }
    return json.loads(json.dumps(out))


# ---------------------------------------------------------------------------------------------------------------
# Screen


def pp(fraction: float) -> str:
    """A difference in percentage points."""
    return f"{100 * fraction:+.1f}"


def text_lines(result: dict[str, Any], pa: dict[str, Any], pb: dict[str, Any], arm_a: str, arm_b: str) -> list[str]:
    lines = [
        f"compare B = {result['run_b']} ({arm_b} arm, backbone {pb.get('backbone')}, guard {pb.get('guard')}) against "
        f"A = {result['run_a']} ({arm_a} arm, backbone {pa.get('backbone')}, guard {pa.get('guard')}): B - A in "
        "percentage points (pp), paired by suite, task, init state, seed and stress condition",
        f"  B differs from A in: {'; '.join(result['differs']) or 'nothing recorded (an A/A comparison)'}",
    ]
    for note in result.get("unfinished", []):
        lines.append(f"  unfinished: {note}")
    if result["accepted"]:
        lines.append(f"  accepted protocol differences (--accept): {'; '.join(result['accepted'])}")
    if result["left_out_conditions"]:
        lines.append(f"  left out (defined differently, --comparable-only): {', '.join(result['left_out_conditions'])}")
    lines.append(f"  pairs: {result['pairs']} shared; A has {result['only_a']} and B has {result['only_b']} that the "
                 "other run lacks (left out)")
    for sid, c in result["conditions"].items():
        lo, hi = c["score_interval"]["interval"]
        mc = c["mcnemar"]
        unreached = [side for side in ("a", "b") if (c.get(f"reach_{side}") or {}).get("status") == "does not reach"]
        mark = f" (does not reach the backbone of {' and '.join(s.upper() for s in unreached)})" if unreached else ""
        lines.append(
            f"  {sid}{mark}: A {c['a']['successes']}/{c['pairs']}, B {c['b']['successes']}/{c['pairs']}, "
            f"B - A {pp(c['difference'])} pp, 95% score interval [{pp(lo)}, {pp(hi)}] pp, discordant B-only "
            f"{c['b_only']} A-only {c['a_only']}, McNemar p {mc['p_two_sided']:.3g} (Holm {mc['p_holm']:.3g})")
    ni = result.get("non_inferiority")
    if ni is not None:
        margin = f"{100 * ni['margin']:g} pp"
        said = {"shown": f"shown: lower bound {pp(ni['lower'])} pp > -{margin}",
                "regression": f"regression: B is worse than A (B - A {pp(ni['difference'])} pp, lower bound "
                              f"{pp(ni['lower'])} pp)",
                "inconclusive": f"inconclusive: lower bound {pp(ni['lower'])} pp <= -{margin}"
                                + (f"; about {ni['pairs_needed']} pairs at these rates would decide"
                                   if ni.get("pairs_needed") else "")}[ni["verdict"]]
        lines.append(f"  non-inferiority of B to A on the clean condition (margin {margin}): {said}")
    aa = result.get("unguarded_agreement")
    if aa is not None:
        lines.append(f"  A/A: the unguarded arms differ in {aa['success_differs']} of {aa['pairs']} pairs' success "
                     f"and {aa['digest_differs']} pairs' executed actions")
    return lines


def _arm(choice: str | None, records: list, flag: str) -> str:
    arms = {r.arm for r in records}
    if choice is None:
        return "guarded" if "guarded" in arms else "unguarded"
    if choice not in arms:
        raise UsageError(f"{flag} {choice}: that run has no {choice} arm (it has: {', '.join(sorted(arms))})")
    return choice
