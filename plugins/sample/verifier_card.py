"""The verifier's model card beside its weights: `<model>.card.json` (the declaration) and `<model>.card.md` (a table).

The card is written from the model file's own declaration, so the two cannot disagree.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any


def card_paths(model: str | Path) -> tuple[Path, Path]:
    model = Path(model)
    return model.with_suffix(".card.json"), model.with_suffix(".card.md")


def _num(x: Any, nd: int = 3) -> str:
    return "n/a" if x is None else f"{x:.{nd}f}"


LABEL_WORDS = {
    # what the card's ranking rows measure against, by the label the verifier was trained on
    "expert": {"ranking": "the expert's ranking", "pick": "the expert's nearest",
               "distance": "distance to the expert: pick / candidate 0 / random / nearest"},
    "consequence": {"ranking": "the simulated outcomes", "pick": "a candidate whose simulation succeeds",
                    "distance": "simulated failure rate: pick / candidate 0 / random / best"},
}


def label_words(data: dict[str, Any]) -> dict[str, str]:
    """The card's wording for the label its data were ranked by (a card from before labels were named: expert)."""
    return LABEL_WORDS.get(str(data.get("label") or "expert"), LABEL_WORDS["expert"])


def card_markdown(meta: dict[str, Any]) -> str:
    """A short Markdown table of what the model is and how it did on held-out episodes."""
    card, spec = meta["card"], meta["inputs"]
    te, tr = card["heldout"], card["train"]
    v = te["value"]
    d = te["distance_to_expert"]
    words = label_words(card.get("data") or {})
    lines = [
        f"# Verifier model card ({meta['role']})",
        "",
        f"Inputs: cameras {', '.join(spec['cameras'])} at {spec['image_size']}x{spec['image_size']}, proprio "
        f"{spec['proprio_dim']}-D, chunk {spec['chunk_len']} x {spec['action_dim']}, hashed bag of words of "
        f"{spec['vocab_size']}. ReST rounds: {meta['rounds']}. Data sha256 {meta['data_digest'][:16]}, weights "
        f"sha256 {meta['weights_digest'][:16]}.",
        f"Trained on: {training_data(card.get('data') or {})}.",
        "",
        "| measure | held out | train |",
        "|---|---|---|",
        f"| episodes / queries | {te['episodes']} / {te['queries']} | {tr['episodes']} / {tr['queries']} |",
        f"| pairwise accuracy vs {words['ranking']} (chance 0.5) | {_num(te['pairwise_accuracy'])} | "
        f"{_num(tr['pairwise_accuracy'])} |",
        f"| pick is {words['pick']} (chance {_num(te['top1_chance'])}) | {_num(te['top1_accuracy'])} | "
        f"{_num(tr['top1_accuracy'])} |",
        f"| {words['distance']} | {_num(d['verifier_pick'])} / "
        f"{_num(d['first_candidate'])} / {_num(d['random_candidate'])} / {_num(d['nearest_candidate'])} | |",
        f"| value head, failure: AUC | {_num(v['auc_failure'])} | |",
        f"| value head, failure: Brier (base rate's) | {_num(v['brier_failure'], 4)} "
        f"({_num(v['brier_base_rate'], 4)}) | |",
        "",
    ]
    return "\n".join(lines)


def training_data(data: dict[str, Any]) -> str:
    """What the training queries were: the stress conditions their episodes ran under, the proposals and K, the
    selectors that chose what was executed (a card written before these were recorded says "not recorded")."""
    def joined(key: str) -> str:
        values = data.get(key)
        return ", ".join(str(v) for v in values) if values else "not recorded"

    return (f"conditions {joined('conditions')}; proposals {joined('proposals')}; K {joined('k')}; "
            f"executed by {joined('selectors')}; label {data.get('label') or 'expert'}")


def write_card(model: str | Path, meta: dict[str, Any]) -> tuple[Path, Path]:
    js, md = card_paths(model)
    js.write_text(json.dumps(meta, indent=1, sort_keys=True) + "\n")
    md.write_text(card_markdown(meta))
    return js, md
