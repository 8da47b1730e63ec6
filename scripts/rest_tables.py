"""The tables of a `scripts/rest_campaign.sh` campaign: per evaluation family, the guard without learned channels
and with each round's V, failure predictor and both (paired rows, exact McNemar, cost); per round, the models'
metrics on their own test episodes (model card) and on the held-out official episodes; the repair strategies.

    python scripts/rest_tables.py OUT
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from guard_tables import HEADER, condition, guard_counts, load, paired_row  # noqa: E402

ARMS = ("value", "neural", "both")


def fmt(x: float | None, digits: int = 3) -> str:
    return "n/a" if x is None else f"{x:.{digits}f}"


def round_rows(out: Path) -> list[str]:
    rest = json.loads((out / "value" / "rest.json").read_text())
    heldout = {}
    if (out / "heldout_metrics.jsonl").exists():
        for line in (out / "heldout_metrics.jsonl").read_text().splitlines():
            if line.strip():
                row = json.loads(line)
                heldout[Path(row["models"]).name] = row
    lines = ["| round | collected episodes (successes) | transitions kept (episodes) | test: Brier (base rate) | "
             "test: ECE | test: AUC | test: V ranking | held-out official: Brier (constant) | ECE | AUC | V ranking |",
             "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for r in rest["rounds"]:
        m, h = r["metrics"], heldout.get(f"round-{r['round']}", {})
        lines.append(
            f"| {r['round']} | {r['episodes']} ({r['successes']}) | {r['transitions']} ({r['kept_episodes']}) | "
            f"{fmt(m['brier'], 4)} ({fmt(m['brier_base_rate'], 4)}) | {fmt(m['ece'])} | {fmt(m['auc'])} | "
            f"{fmt(m['value_ranking_accuracy'])} | "
            + (f"{fmt(h['brier'], 4)} ({fmt(h['brier_constant_failure_rate'], 4)}) | {fmt(h['ece'])} | "
               f"{fmt(h['auc'])} | {fmt(h['value_ranking_accuracy'])} |" if h else "| | | |"))
    return lines


def family_rows(out: Path, family: Path) -> list[str]:
    rounds = len(json.loads((out / "value" / "rest.json").read_text())["rounds"])
    names = ["base"] + [f"r{r}-{a}" for r in range(1, rounds + 1) for a in ARMS]
    rows = []
    for name in names:
        loaded = load(family / name) if (family / name).exists() else None
        if loaded is not None:
            label = "no learned channel" if name == "base" else name.replace("-", ": ").replace("both", "V + failure predictor")
            rows.append(paired_row(label, *loaded))
    return rows


def repair_rows(out: Path, family: str) -> list[str]:
    head = ("| repair | guarded | won / lost | McNemar p | interventions / reviewed | backbone calls + channel "
            "re-draws / episode (extra) | reward-center evaluations / episode |\n| --- | --- | --- | --- | --- | --- | --- |")
    rows = [head]
    runs = [("vote (default)", out / "eval" / family / "base")] + [
        (p.name, p) for p in sorted((out / "repair" / family).iterdir()) if p.is_dir()]
    for label, run in runs:
        loaded = load(run)
        if loaded is None:
            continue
        summary, records = loaded
        c = condition(summary)
        m = c["paired"]["mcnemar"]
        g = guard_counts(records)
        evals = [(r.get("guard_report") or {}).get("reward_center_evaluations", 0) for r in records if r["arm"] == "guarded"]
        a = c["arms"]["guarded"]
        rows.append(f"| {label} | {a['successes']}/{a['episodes']} | {m['guarded_only']} / {m['unguarded_only']} | "
                    f"{m['p_two_sided']:.2g} | {g['interventions']:.0f} / {g['reviewed']:.0f} | "
                    f"{g['extra_per_episode']:.1f} | {sum(evals) / max(1, len(evals)):.1f} |")
    return rows


def main(argv: list[str]) -> int:
    out = Path(argv[0])
    print("### The loop's rounds: the models' metrics\n")
    print("\n".join(round_rows(out)))
    for family in sorted(p for p in (out / "eval").iterdir() if p.is_dir()):
        print(f"\n### Evaluation under `{family.name}` (severity 3), guarded arm per learned channel\n")
        print(HEADER)
        print("\n".join(family_rows(out, family)))
    if (out / "repair").exists():
        for family in sorted(p.name for p in (out / "repair").iterdir() if p.is_dir()):
            print(f"\n### Repair strategies at equal budget under `{family}` (severity 3)\n")
            print("\n".join(repair_rows(out, family)))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
