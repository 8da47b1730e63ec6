"""A run's configuration, resolved and validated before anything is written.

`RunConfig` is plain data (it crosses into worker processes); `resolve()` turns the user's names and strings into
checked extension classes and parameter objects, raising `UsageError` for anything the user must fix.
"""

from __future__ import annotations

import dataclasses
import re
from dataclasses import dataclass, field
from typing import Any

from harness.errors import UsageError
from harness.interfaces.params import as_dict, parse_params
from harness.interfaces.reach import backbone_reads, combine, reach, stressor_changes
from harness.interfaces.registry import Entry, Registry
from harness.infra.rng import stable_hash

GUARD_OFF = "off"
GUARD_ON = "on"
RENDER_MODES = ("on-demand", "every-step")
_RANGE_ITEM = re.compile(r"^\s*(\d+)\s*(?:-\s*(\d+)\s*)?$")


def parse_index_list(text: str, *, what: str, upper: int) -> list[int]:
    """`"0,3,5-9"` -> [0, 3, 5, 6, 7, 8, 9]; every index must be in [0, upper). Order kept, duplicates refused."""
    if text is None or not str(text).strip():
        raise UsageError(f"--{what} is empty; give indices like 0,3,5-9")
    out: list[int] = []
    for part in str(text).split(","):
        m = _RANGE_ITEM.match(part)
        if not m:
            raise UsageError(f"--{what} {text!r}: '{part.strip()}' is not an index or a range like 5-9")
        lo = int(m.group(1))
        hi = int(m.group(2)) if m.group(2) is not None else lo
        if hi < lo:
            raise UsageError(f"--{what} {text!r}: range {lo}-{hi} runs backwards")
        for i in range(lo, hi + 1):
            if i >= upper:
                raise UsageError(f"--{what} {text!r}: index {i} is out of range (valid: 0-{upper - 1})")
            if i in out:
                raise UsageError(f"--{what} {text!r}: index {i} is given twice")
            out.append(i)
    return out


@dataclass(frozen=True)
class StressCondition:
    """One stress configuration of a run: stressors with their severity and overrides (empty = no stress)."""

    stressors: tuple[tuple[str, int, tuple[tuple[str, str], ...]], ...] = ()

    @property
    def stress_id(self) -> str:
        """`a@3+b@3`, with `#` and a hash of the overrides when there are any; `none` without stressors."""
        if not self.stressors:
            return "none"
        return "+".join(f"{name}@{sev}" for name, sev, _ in self.stressors) + self._overrides_suffix()

    def _overrides_suffix(self) -> str:
        overrides = [(n, o) for n, _, o in self.stressors if o]
        return f"#{stable_hash(repr(overrides), digits=6)}" if overrides else ""

    @property
    def label(self) -> str:
        """The condition without its severities (`a+b#1f2e3d`): what a severity sweep keeps fixed."""
        if not self.stressors:
            return "none"
        return "+".join(name for name, _, _ in self.stressors) + self._overrides_suffix()

    @property
    def severity(self) -> int | None:
        """The common level when every stressor has the same one (a sweep's point), else None."""
        levels = {sev for _, sev, _ in self.stressors}
        return levels.pop() if len(levels) == 1 else None

    @property
    def slug(self) -> str:
        """`a3_b3` (`none` without stressors): the condition in a default run directory name."""
        return "_".join(f"{name}{sev}" for name, sev, _ in self.stressors) or "none"

    def describe(self) -> dict[str, Any]:
        """The summary's `stress` entry: label, common severity, and (name, severity) per stressor."""
        return {"label": self.label, "severity": self.severity,
                "parts": [[name, sev] for name, sev, _ in self.stressors]}

    def to_dict(self) -> dict[str, Any]:
        """JSON form for the manifest (`config.conditions`); `from_dict` reads it back to the same condition."""
        return {"id": self.stress_id,
                "stressors": [{"name": name, "severity": sev, "overrides": dict(overrides)}
                              for name, sev, overrides in self.stressors]}

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> "StressCondition":
        """The condition `to_dict` wrote; refuses an entry whose `id` no longer matches its stressors (an edited
        manifest would otherwise resume under another condition's records)."""
        condition = cls(tuple((str(s["name"]), int(s["severity"]), tuple((str(k), v) for k, v in s["overrides"].items()))
                              for s in data["stressors"]))
        if "id" in data and data["id"] != condition.stress_id:
            raise ValueError(f"stress condition {data['id']!r} lists stressors that make {condition.stress_id!r}")
        return condition

    @classmethod
    def all_from_config(cls, config: dict[str, Any]) -> tuple["StressCondition", ...]:
        """The conditions of a manifest's `config` (its `conditions`, or `conditions_full` in manifests written
        before conditions serialised themselves, where `conditions` held only the ids)."""
        if "conditions_full" in config:
            return tuple(cls(tuple((n, s, tuple(map(tuple, o))) for n, s, o in c)) for c in config["conditions_full"]) \
                or (cls(),)
        return tuple(cls.from_dict(c) for c in config.get("conditions", [])) or (cls(),)


@dataclass(frozen=True)
class RunConfig:
    suite: str
    tasks: tuple[int, ...]
    inits: tuple[int, ...]
    backbone: str = "scripted"
    backbone_opts: tuple[tuple[str, str], ...] = ()
    conditions: tuple[StressCondition, ...] = (StressCondition(),)
    guard: str | None = None
    guard_opts: tuple[tuple[str, str], ...] = ()
    calibration: str | None = None
    seed: int = 0
    workers: int = 1
    episode_timeout: float | None = None
    retries: int = 1
    action_bounds: str = "pass"
    render: str = "on-demand"
    save_trajectories: bool = False
    video: int = 0
    # Demonstration capture (`rcrm-harness demos`): None = off, else the frame size kept (0 = native 256).
    demo_frames: int | None = None
    plugins: tuple[str, ...] = ()
    executor: str = "local"
    address: str | None = None
    # Overrides the suite's official budget (short horizons for wiring tests); recorded in the protocol.
    max_steps: int | None = None
    # `inits` index the suite's official init states, or fresh placements of this seed (harness.infra.init_source).
    init_source: str = "official"
    init_seed: int | None = None
    # auto: one served model shared by the workers for a GPU backbone, a copy per worker otherwise (harness.pipeline.shared_model)
    model_copies: str = "auto"
    # "guarded": run that arm alone (ReST collection with the recording guard, which changes no action; or a guard
    # re-measured against an earlier run's unguarded records). None: every arm of the run.
    only_arm: str | None = None
    # Set by the run for its workers, never by the user: the addresses of the shared model's servers.
    served_at: tuple[str, ...] = ()

    @property
    def arms(self) -> tuple[str, ...]:
        if self.guard is None:
            return ("unguarded",)
        return (self.only_arm,) if self.only_arm else ("unguarded", "guarded")

    def as_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["conditions"] = [c.to_dict() for c in self.conditions]
        return d


@dataclass
class Resolved:
    """Checked classes and parameter objects for a `RunConfig` (built in the parent and in every worker)."""

    config: RunConfig
    suite_entry: Entry
    backbone_entry: Entry
    backbone_params: Any
    guard_entry: Entry | None
    guard_params: Any
    stress: dict[str, list[tuple[Entry, int, Any]]] = field(default_factory=dict)

    def describe_stress(self, condition: StressCondition) -> list[dict[str, Any]]:
        return [
            {"name": e.name, "version": e.cls.version, "channel": e.cls.channel, "severity": sev,
             "params": as_dict(p), "origin": str(e.origin)}
            for e, sev, p in self.stress[condition.stress_id]
        ]


def resolve(config: RunConfig, registry: Registry) -> Resolved:
    suite_entry = registry.get("suite", config.suite)
    backbone_entry = registry.get("backbone", config.backbone)
    backbone_params = parse_params(backbone_entry.cls.Params, dict(config.backbone_opts), owner=f"backbone {config.backbone}")
    guard_entry = None
    guard_params = None
    if config.guard is not None:
        guard_entry = registry.get("guard", config.guard)
        guard_params = parse_params(guard_entry.cls.Params, dict(config.guard_opts), owner=f"guard {config.guard}")
    elif config.guard_opts:
        raise UsageError("--guard-opt needs a guard: add --guard on")
    stress: dict[str, list[tuple[Entry, int, Any]]] = {}
    for condition in config.conditions:
        resolved = []
        for name, severity, overrides in condition.stressors:
            entry = registry.get("stressor", name)
            cls = entry.cls
            if severity not in cls.severities:
                raise UsageError(f"--severity {severity}: must be in 0..5")
            base = parse_params(cls.Params, cls.severities[severity], owner=name)
            params = parse_params(cls.Params, dict(overrides), owner=name, base=base)
            resolved.append((entry, severity, params))
        stress[condition.stress_id] = resolved
    return Resolved(config, suite_entry, backbone_entry, backbone_params, guard_entry, guard_params, stress)


def guard_name(choice: str, registry: Registry) -> str | None:
    """`--guard off|on|NAME` -> None or a registered guard name (`on` = the guard that declares itself the default,
    RCRM-Guard among the built-ins)."""
    if choice == GUARD_OFF:
        return None
    if choice == GUARD_ON:
        return default_guard(registry, "--guard on")
    registry.get("guard", choice)
    return choice


def default_guard(registry: Registry, flag: str) -> str:
    name = registry.default("guard")
    if name is None:
        raise UsageError(f"{flag}: no registered guard declares itself the default; name one with --guard NAME "
                         f"({', '.join(registry.names('guard')) or 'none is registered'})")
    return name


def stress_conditions(
    names: str, severities: str | None, overrides: dict[str, str], registry: Registry
) -> tuple[StressCondition, ...]:
    """`--stress a,b --severity 1-5 --stress-opt a.x=1` -> one condition per severity level."""
    parts = [n.strip() for n in (names or "none").split(",") if n.strip()]
    if not parts or parts == ["none"]:
        if severities is not None:
            raise UsageError("--severity needs a stressor: add --stress NAME")
        if overrides:
            raise UsageError("--stress-opt needs a stressor: add --stress NAME")
        return (StressCondition(),)
    if "none" in parts:
        raise UsageError("--stress none cannot be combined with other stressors")
    twice = sorted({n for n in parts if parts.count(n) > 1})
    if twice:
        # Two copies would share one random key (the name) and one --stress-opt namespace.
        raise UsageError(f"--stress {names}: {', '.join(twice)} is given twice")
    entries = [registry.get("stressor", n) for n in parts]
    per_stressor: dict[str, list[tuple[str, str]]] = {e.name: [] for e in entries}
    for key, value in overrides.items():
        if "." not in key:
            raise UsageError(f"--stress-opt {key}={value}: expected STRESSOR.PARAM=VALUE")
        owner, pname = key.split(".", 1)
        if owner not in per_stressor:
            raise UsageError(f"--stress-opt {key}={value}: stressor '{owner}' is not in --stress {names}")
        per_stressor[owner].append((pname, value))
    if severities is None:
        levels_per = [[e.cls.default_severity] for e in entries]
        levels = None
    else:
        levels = parse_index_list(severities, what="severity", upper=6)
        levels_per = None
    conditions = []
    level_rows = [[lv] * len(entries) for lv in levels] if levels is not None else [[lv[0] for lv in levels_per]]
    for row in level_rows:
        conditions.append(
            StressCondition(
                tuple((e.name, sev, tuple(sorted(per_stressor[e.name]))) for e, sev in zip(entries, row))
            )
        )
    return tuple(conditions)


def condition_reach(resolved: Resolved) -> dict[str, dict[str, Any]]:
    """Per stress condition of a resolved run: its status, each stressor's status and changes, what the backbone
    reads (what the manifest carries and `run` warns about)."""
    entry = resolved.backbone_entry
    reads = backbone_reads(entry.cls, resolved.backbone_params)
    out: dict[str, dict[str, Any]] = {}
    for stress_id, stressors in resolved.stress.items():
        if not stressors:
            continue
        changes = {s.name: stressor_changes(s.cls, params) for s, _severity, params in stressors}
        per = {name: reach(c, reads) for name, c in changes.items()}
        out[stress_id] = {
            "status": combine(per.values()),
            "stressors": per,
            "changes": {name: None if c is None else sorted(c) for name, c in changes.items()},
            "backbone": entry.name,
            "backbone_reads": None if reads is None else sorted(reads),
        }
    return out
