"""`rcrm-harness list`: every suite, backbone, stressor and guard, with where it comes from."""

from __future__ import annotations

import argparse

from harness.params import describe
from harness.registry import KINDS, build_registry


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("list", help="list suites, backbones, stressors, guards and plugins")
    p.add_argument("--plugin", action="append", default=[], metavar="MODULE", help="also load this module")
    p.add_argument("--params", action="store_true", help="show every parameter with its range")
    p.set_defaults(handler=main)


def main(args: argparse.Namespace) -> int:
    registry = build_registry(tuple(args.plugin))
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
                extra = f" [channel {cls.channel}, default severity {cls.default_severity}]"
            elif kind == "backbone":
                missing = cls.available()
                extra = f" [not installed: {missing}]" if missing else ""
                note = getattr(cls, "list_note", "")  # what a backbone can and cannot do, in its own words
                extra += f" [{note}]" if note else ""
            elif kind == "guard" and cls.privileged:
                extra = " [privileged]"
            print(f"  {e.name:<28} {cls.version:<6} {str(e.origin):<24} {cls.summary}{extra}")
            if args.params and getattr(cls, "Params", None) is not None:
                for name, tp, default, rng, help_text in describe(cls.Params):
                    print(f"      {name} ({tp}, default {default!r}, {rng}) {help_text}")
                if kind == "stressor":
                    for level, values in sorted(cls.severities.items()):
                        print(f"      severity {level}: {values}")
    print("plugins:")
    for status in registry.plugins:
        print(f"  {status.line()}")
    return 0
