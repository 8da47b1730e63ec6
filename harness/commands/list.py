"""`rcrm-harness list`: every suite, backbone, stressor, guard and plugin command, with where it comes from.

Each stressor line says whether it reaches the chosen backbone (`--backbone`, default the run's default, scripted):
whether it changes an input that backbone reads (`harness.interfaces.reach`). `--params` prints every parameter with its
neutral value (severity 0), the value at each stressor's default severity (what a run uses when no `--severity` is given), its
range, and the severity table.
"""

from __future__ import annotations

import argparse

from harness.commands.options import add_backbone_options
from harness.interfaces.params import describe, parse_params, split_assignments
from harness.interfaces.reach import UNKNOWN, backbone_reads, describe as describe_inputs, reach, stressor_changes
from harness.interfaces.registry import KINDS, build_registry


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("list", help="list suites, backbones, stressors, guards, plugin commands and plugins", description=__doc__)
    p.add_argument("--plugin", action="append", default=[], metavar="MODULE", help="also load this module")
    p.add_argument("--params", action="store_true",
                   help="show every parameter: its neutral value (severity 0) and what a run uses (default severity), range")
    add_backbone_options(p, help="say which stressors reach this backbone (default: the run's default; what it "
                         "reads may depend on its options: a checkpoint's cameras)")
    p.set_defaults(handler=main)


def main(args: argparse.Namespace) -> int:
    registry = build_registry(tuple(args.plugin))
    backbone = registry.get("backbone", args.backbone)
    backbone_params = parse_params(backbone.cls.Params, split_assignments(args.backbone_opt, flag="--backbone-opt"),
                                   owner=f"backbone {backbone.name}")
    reads = backbone_reads(backbone.cls, backbone_params)
    for kind in KINDS:
        entries = [registry.entries[kind][n] for n in registry.names(kind)]
        print(f"{kind}s ({len(entries)}):")
        for e in entries:
            cls = e.cls
            extra = ""
            if kind == "suite":
                aliases = ", ".join(cls.aliases)
                extra = f" [max_steps {cls.max_steps}{'; aliases ' + aliases if aliases else ''}]"
            elif kind == "stressor":
                level = cls.default_severity
                used = parse_params(cls.Params, cls.severities[level], owner=e.name)
                status = reach(stressor_changes(cls, used), reads)
                said = f"{status} {backbone.name}" if status != UNKNOWN else f"may or may not reach {backbone.name}"
                extra = f" [channel {cls.channel}, default severity {level}; {said}]"
            elif kind == "backbone":
                missing = cls.available()
                extra = f" [not installed: {missing}]" if missing else ""
                if e.name == backbone.name:
                    extra += f" [reads {describe_inputs(reads)}]"
                note = getattr(cls, "list_note", "")  # what a backbone can and cannot do, in its own words
                extra += f" [{note}]" if note else ""
            elif kind == "guard" and cls.privileged:
                extra = " [privileged]"
            elif kind == "guard" and cls.privileged_when:
                extra = f" [privileged with {cls.privileged_when}]"
            print(f"  {e.name:<28} {cls.version:<6} {str(e.origin):<24} {cls.summary}{extra}")
            if args.params and getattr(cls, "Params", None) is not None:
                table = cls.severities if kind == "stressor" else {}
                used = table.get(cls.default_severity, {}) if table else {}
                for name, tp, default, rng, help_text in describe(cls.Params):
                    if name in used:
                        # The severity table sets this parameter: the dataclass default is never what a run uses.
                        value = (f"neutral {table[0].get(name)!r}, severity {cls.default_severity} (default) "
                                 f"{used[name]!r}")
                    else:
                        value = f"default {default!r}"
                    print(f"      {name} ({tp}, {value}, {rng}) {help_text}")
                if kind == "stressor":
                    for level, values in sorted(cls.severities.items()):
                        print(f"      severity {level}: {values}")
    print("plugins:")
    for status in registry.plugins:
        print(f"  {status.line()}")
    return 0
