"""Whether a stressor can reach a backbone: what the stressor changes against what the backbone reads.

Both sides speak one vocabulary of inputs, declared on their interfaces (`Stressor.changes`, `Backbone.reads`):

    camera             any camera image ("camera:agentview", "camera:robot0_eye_in_hand" name one)
    proprio            the 8-D proprio vector and the robot-state readings
    instruction        the instruction text
    sim                privileged simulator state (a backbone that reads it) / the simulated world (a stressor)
    action             the actions as executed

A stressor that changes the world (`sim`) or the executed actions (`action`) reaches every backbone: the episode
itself changes whatever the backbone reads. Any other stressor reaches a backbone only through an input the backbone
reads: pixel noise on a backbone that reads no camera leaves every episode exactly as without stress, so that
condition is a clean run under another name. A side that declares nothing is `unknown`, never "does not reach".
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any

from harness.errors import UsageError

INPUTS = ("camera", "proprio", "instruction", "sim", "action")
# Changes that act on the episode itself, not on a reading: they reach whatever the backbone reads.
WORLD = frozenset({"sim", "action"})

REACHES = "reaches"
DOES_NOT_REACH = "does not reach"
UNKNOWN = "unknown"


def check_inputs(values: Iterable[str] | None, owner: str) -> frozenset[str] | None:
    """A declared set of inputs, checked against the vocabulary (`TypeError` names the owner: a plugin bug)."""
    if values is None:
        return None
    if isinstance(values, str):
        raise TypeError(f"{owner}: declare inputs as a set of names, not the string {values!r}")
    out = frozenset(values)
    for value in out:
        base, _, detail = str(value).partition(":")
        if base not in INPUTS or (detail and base != "camera"):
            raise TypeError(f"{owner}: unknown input {value!r} (valid: {', '.join(INPUTS)}, camera:<camera name>)")
    return out


def camera_inputs(cameras: Iterable[str]) -> frozenset[str]:
    """The inputs of reading (or changing) these cameras."""
    return frozenset(f"camera:{c}" for c in cameras)


def _overlap(a: str, b: str) -> bool:
    """One input meets another: equal, or the same kind where one side names no particular camera."""
    if a == b:
        return True
    base_a, _, detail_a = a.partition(":")
    base_b, _, detail_b = b.partition(":")
    return base_a == base_b and not (detail_a and detail_b)


def reach(changes: frozenset[str] | None, reads: frozenset[str] | None) -> str:
    """`reaches`, `does not reach`, or `unknown` (a side that declared nothing)."""
    if changes is None:
        return UNKNOWN
    if changes & WORLD:
        return REACHES
    if reads is None:
        return UNKNOWN
    return REACHES if any(_overlap(c, r) for c in changes for r in reads) else DOES_NOT_REACH


def combine(statuses: Iterable[str]) -> str:
    """A condition reaches the backbone when one of its stressors does; it does not when none of them does."""
    seen = set(statuses)
    if REACHES in seen:
        return REACHES
    if UNKNOWN in seen or not seen:
        return UNKNOWN
    return DOES_NOT_REACH


def describe(inputs: frozenset[str] | None) -> str:
    if inputs is None:
        return "undeclared inputs"
    return ", ".join(sorted(inputs)) or "nothing"


def backbone_reads(cls: type, params: object) -> frozenset[str] | None:
    """What a backbone class declares it reads with these parameters (a malformed declaration: one line)."""
    return _declared(cls.reads(params), f"backbone {cls.name}: reads()")  # type: ignore[attr-defined]


def stressor_changes(cls: type, params: object) -> frozenset[str] | None:
    """What a stressor class declares it changes with these parameters."""
    return _declared(cls.changes(params), f"stressor {cls.name}: changes()")  # type: ignore[attr-defined]


def _declared(values: Iterable[str] | None, owner: str) -> frozenset[str] | None:
    try:
        return check_inputs(values, owner)
    except TypeError as exc:
        raise UsageError(f"{exc}; fix the plugin's declaration") from None


def warning_lines(reach_by_condition: dict[str, dict[str, Any]]) -> list[str]:
    """What `run` says before episode one about conditions that cannot (or may not) reach the backbone."""
    lines = []
    unknown = []
    for stress_id, info in reach_by_condition.items():
        backbone = info["backbone"]
        reads = ", ".join(info["backbone_reads"] or []) or "nothing"
        if info["status"] == DOES_NOT_REACH:
            what = "; ".join(f"{name} changes {', '.join(c) if c else 'nothing'}"
                             for name, c in info["changes"].items())
            lines.append(
                f"warning: stress condition {stress_id} does not reach backbone {backbone} ({what}; {backbone} reads "
                f"{reads}): the backbone acts as without stress (only a guard that reads it can see it); records and "
                "summary mark the condition 'does not reach'"
            )
        elif info["status"] == UNKNOWN:
            unknown.append(stress_id)
    if unknown:
        backbone = next(iter(reach_by_condition.values()))["backbone"]
        lines.append(f"note: whether {', '.join(unknown)} reaches backbone {backbone} is unknown: a plugin declares "
                     "no inputs (Backbone.reads, Stressor.changes)")
    return lines


def reach_from_records(stress_entries: Iterable[list[dict[str, object]]]) -> dict[str, object] | None:
    """A condition's reach from its records' `stress` lists (None for a condition without stressors): what the
    summary carries, so that a report recomputed from records says it too."""
    per: dict[str, str] = {}
    for entries in stress_entries:
        for e in entries:
            name = str(e.get("name"))
            status = str(e.get("reach", UNKNOWN))
            per[name] = status if per.get(name, status) == status else UNKNOWN
    if not per:
        return None
    return {"status": combine(per.values()), "stressors": per}
