"""`rcrm-harness verifier train`: fit the learned verifier on sample-and-verify dumps and write its model file.

    rcrm-harness verifier train --data r0.run/dump r1.run/dump --out verifier.pt --rounds 2

writes `verifier.pt` (weights and declaration: role, inputs, data digest, rounds, model card), `verifier.card.json`
and `verifier.card.md`. The held-out share is whole episodes. The ReST rounds that produce the dumps are
`scripts/verifier_rest.sh`: each round runs the guard with the current verifier, adds its dump, and retrains.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from harness.interfaces.command import Command
from harness.errors import UsageError


class VerifierCommand(Command):
    name = "verifier"
    version = "1.0"
    summary = "train the learned verifier of sample-and-verify on per-query dumps"

    @classmethod
    def add_parser(cls, sub: argparse._SubParsersAction) -> None:
        p = sub.add_parser(cls.name, help=cls.summary, description=__doc__,
                           formatter_class=argparse.RawDescriptionHelpFormatter)
        actions = p.add_subparsers(dest="verifier_action", metavar="ACTION")
        t = actions.add_parser("train", help="train a verifier model from dumps")
        t.add_argument("--data", nargs="+", required=True, metavar="DUMP",
                       help="dump folders (the sample guard's --guard-opt dump=DIR)")
        t.add_argument("--records", nargs="+", metavar="RECORDS",
                       help="records.jsonl files with the episodes' outcomes (default: records.jsonl in or beside "
                            "each dump folder)")
        t.add_argument("--out", required=True, metavar="MODEL", help="the model file to write (e.g. verifier.pt)")
        t.add_argument("--label", choices=("expert", "consequence"), default="expert",
                       help="what ranks a query's candidates: expert (the distance to the expert's chunk, from "
                            "--guard-opt label=expert) or consequence (each candidate's simulated outcome, from "
                            "--guard-opt label=rollout)")
        t.add_argument("--rounds", type=int, default=1, help="ReST rounds behind the data, for the card (default 1)")
        t.add_argument("--seed", type=int, default=0)
        t.add_argument("--epochs", type=int, default=30)
        t.add_argument("--heldout", type=float, default=0.25, help="share of episodes held out (default 0.25)")
        t.add_argument("--lr", type=float, default=1e-3)
        t.add_argument("--width", type=int, default=64, help="network width (default 64)")
        t.add_argument("--vocab", type=int, default=512, help="hashed bag-of-words size (default 512)")
        t.add_argument("--value-weight", type=float, default=0.5,
                       help="weight of the value head's loss (0: no value channel is learned; default 0.5)")
        t.set_defaults(handler=_train)
        p.set_defaults(handler=lambda args: _no_action(p))


def _no_action(p: argparse.ArgumentParser) -> int:
    p.print_help(sys.stderr)
    return 2


def _train(args: argparse.Namespace) -> int:
    from harness.plugins.sample.verifier_data import dump_sources
    from harness.plugins.sample.verifier_fit import fit_from_dumps
    from harness.plugins.sample.verifier_train import TrainConfig

    if args.rounds < 1:
        raise UsageError(f"--rounds {args.rounds}: must be >= 1")
    if not 0 < args.heldout < 1:
        raise UsageError(f"--heldout {args.heldout}: must be in (0, 1)")
    if args.epochs < 1 or args.width < 4 or args.vocab < 8:
        raise UsageError("--epochs must be >= 1, --width >= 4, --vocab >= 8")
    if not args.lr > 0 or not args.value_weight >= 0:
        raise UsageError(f"--lr {args.lr} must be > 0 and --value-weight {args.value_weight} >= 0")
    cfg = TrainConfig(seed=args.seed, epochs=args.epochs, heldout=args.heldout, lr=args.lr, width=args.width,
                      value_weight=args.value_weight)
    meta = fit_from_dumps(dump_sources(args.data, args.records), Path(args.out), cfg, rounds=args.rounds,
                          vocab_size=args.vocab, label=args.label)
    te = meta["card"]["heldout"]
    acc = "n/a" if te["pairwise_accuracy"] is None else f"{te['pairwise_accuracy']:.3f}"
    top1 = "n/a" if te["top1_accuracy"] is None else f"{te['top1_accuracy']:.3f}"
    print(f"verifier: {meta['card']['train']['queries']} training queries, {te['queries']} held out "
          f"({te['episodes']} episodes, label {args.label}): pairwise accuracy {acc}, pick = best {top1} (chance "
          f"{te['top1_chance'] or 0:.3f}) -> {args.out}", file=sys.stderr)
    return 0
