"""`rcrm-harness rest`, RCRM-Guard's own command (registered through `register_commands`): the seed paper's ReST loop for RCRM-Guard's learned channels, on the harness's own episodes.

    rcrm-harness rest --suite spatial --backbone scripted --stress action-burst,gripper-flip --rounds 3 --out value/

Each round: collect (an ordinary run, `<out>/round-R.run`, of the backbone under the training stress on init states
disjoint from the official evaluation, with RCRM-Guard recording every decision and scoring with the previous
round's channels) -> filter (`harness.plugins.rcrm.rest.filtering`, recorded) -> label (raw process return from the terminal
outcome, context-centered label with the statistics before the update; context statistics carry over rounds) ->
fit (a calibrated failure predictor for the `neural` channel and V(s') for the `value` channel, on every kept
transition so far, with held-out episodes) -> reconnect (`<out>/round-R/neural.npz`, `value.npz`, `model_card.json`;
the next round's guard loads them, and so can any run: `--guard-opt neural=... value=...`).

Each round collects on placements of its own (`fresh:N@S` becomes `fresh:N@S+R-1` in round R). The collection
guard records and scores but never changes an action, so each round's trajectories are the
backbone's own under the training stress (the learned channels steer evaluation runs, not collection).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from harness.interfaces.command import Command
from harness.commands.options import add_output_options, add_run_options, run_values
from harness.errors import UsageError
from harness.plugins.rcrm.guard import RcrmGuard

DEFAULT_INIT = "fresh:20"


class RestCommand(Command):
    name = "rest"
    version = "1.0"
    summary = "learn RCRM-Guard's value and failure channels from its own episodes (ReST)"

    @classmethod
    def add_parser(cls, sub: argparse._SubParsersAction) -> None:
        _add_parser(sub)


def _add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(RestCommand.name, help=RestCommand.summary,
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_run_options(p, init_default=DEFAULT_INIT, guard=False)
    p.add_argument("--rounds", type=int, default=3, help="rounds of collect -> filter -> label -> fit (default 3)")
    p.add_argument("--gamma", type=float, default=0.99, help="discount of the process return (default 0.99)")
    p.add_argument("--heldout", type=float, default=0.3, help="share of episodes held out for calibration/metrics")
    p.add_argument("--min-decisions", type=int, default=1, help="filter: least logged decisions an episode needs")
    p.add_argument("--max-success-share", type=float, default=None,
                   help="filter: drop successes beyond this share of the kept episodes (default: keep all)")
    add_output_options(p, "folder for the rounds' runs and models")
    p.set_defaults(handler=main)


def round_init(init: str, round_: int) -> str:
    """Fresh placements of a round of their own (`fresh:N@seed+round-1`); any other init source as given."""
    from harness.infra.init_source import is_fresh_spec, parse_fresh

    if not is_fresh_spec(init):
        return init
    count, seed = parse_fresh(init)
    return f"fresh:{count}@{seed + round_ - 1}"


def round_values(args: argparse.Namespace, round_: int, previous: Path | None):
    """Round R's collection run: the guarded arm alone, RCRM-Guard recording (scoring with the previous round's
    channels), on placements and stress realisations of its own."""
    models = () if previous is None else (f"neural={previous / 'neural.npz'}", f"value={previous / 'value.npz'}")
    return run_values(args).but(init=round_init(args.init, round_), seed=args.seed + round_ - 1,
                                guard=RcrmGuard.name, guard_opts=("variant=record", *models), only_arm="guarded")


def main(args: argparse.Namespace) -> int:
    from harness.api.build import build_run
    from harness.api.session import execute
    from harness.plugins.rcrm.centering import ContextCenter
    from harness.results.records import read_records
    from harness.plugins.rcrm.rest.collect import transitions_of
    from harness.plugins.rcrm.rest.filtering import TrajectoryFilter, apply_filter
    from harness.plugins.rcrm.rest.fitting import fit_channels
    from harness.plugins.rcrm.rest.labels import label
    from harness.infra.rng import keyed_generator
    from harness.pipeline.plan import final_records

    if not args.suite:
        raise UsageError("--suite is required (e.g. --suite spatial)")
    if not args.out:
        raise UsageError("--out is required: the folder for the rounds' runs and models (e.g. --out value/)")
    if args.rounds < 1:
        raise UsageError(f"--rounds {args.rounds}: must be >= 1")
    if not 0 < args.gamma <= 1:
        raise UsageError(f"--gamma {args.gamma}: must be in (0, 1]")
    if not 0 < args.heldout < 1:
        raise UsageError(f"--heldout {args.heldout}: must be in (0, 1)")
    if args.max_success_share is not None and not 0 < args.max_success_share <= 1:
        raise UsageError(f"--max-success-share {args.max_success_share}: must be in (0, 1]")
    out = Path(args.out)
    rule = TrajectoryFilter(min_decisions=args.min_decisions, max_success_share=args.max_success_share)
    center = ContextCenter()
    kept_rows = []
    rounds = []
    previous: Path | None = None
    for r in range(1, args.rounds + 1):
        run_dir = out / f"round-{r}.run"
        config, registry = build_run(round_values(args, r, previous))
        code = execute(getattr(args, "argv", ["rest"]), config, registry, run_dir,
                       resume=bool(args.resume and run_dir.exists()), progress=not args.no_progress)
        if code != 0:
            return code
        records = final_records(read_records(run_dir / "records.jsonl"))
        transitions, complete = transitions_of(records, r)
        filtered = apply_filter(transitions, rule, complete)
        rows = label(filtered.kept, gamma=args.gamma, center=center)
        kept_rows += [x for x in rows if x.transition.features.size]
        card = {"filter": rule.describe(), "gamma": args.gamma, "suite": config.suite, "backbone": config.backbone,
                "stress": [c.stress_id for c in config.conditions], "init": args.init, "round": r,
                "command": ["rcrm-harness", *getattr(args, "argv", [])],
                "dropped_episodes": filtered.dropped}
        try:
            fitted = fit_channels(kept_rows, keyed_generator("rcrm-harness/rest", args.seed, r),
                                  heldout=args.heldout, card=card)
        except ValueError as exc:
            print(f"rest: round {r}: cannot fit ({exc}); collect more episodes (--init fresh:N)", file=sys.stderr)
            return 1
        folder = out / f"round-{r}"
        fitted.save(folder)
        m = fitted.card["metrics"]
        guarded = [x for x in records if x.arm == "guarded"]
        rounds.append({"round": r, "episodes": len(guarded), "successes": sum(x.success for x in guarded),
                       "transitions": len(transitions), "kept_episodes": len(filtered.kept_episodes),
                       "models": str(folder), "metrics": m})
        auc = "n/a" if m["auc"] is None else f"{m['auc']:.3f}"
        ranking = "n/a" if m["value_ranking_accuracy"] is None else f"{m['value_ranking_accuracy']:.3f}"
        print(f"rest: round {r}: {len(guarded)} episodes ({rounds[-1]['successes']} successes), "
              f"{len(transitions)} transitions, {len(filtered.kept_episodes)} episodes kept; failure predictor "
              f"Brier {m['brier']:.4f} (base rate {m['brier_base_rate']:.4f}), ECE {m['ece']:.3f}, AUC {auc}; "
              f"V ranking accuracy {ranking} -> {folder}", file=sys.stderr)
        previous = folder
    (out / "rest.json").write_text(json.dumps({"rounds": rounds}, indent=1, default=_default) + "\n")
    return 0


def _default(x):
    import numpy as np

    if isinstance(x, (np.integer, np.floating)):
        return x.item()
    raise TypeError(type(x).__name__)
