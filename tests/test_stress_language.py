"""Language-channel stressors: what the backbone is told, per episode, the same in both arms."""

from __future__ import annotations

import pytest

from harness.interfaces.backbone import EpisodeContext
from harness.interfaces.params import parse_params
from harness.stress.language import SUFFIXES, BlankInstruction, DistractorSuffix, Paraphrase

TEXT = "pick up the black bowl between the plate and the ramekin and place it on the plate"


def told(cls, severity=None, init=0, arm="unguarded", text=TEXT, **overrides):
    base = parse_params(cls.Params, cls.severities[severity], owner=cls.name) if severity is not None else None
    s = cls(parse_params(cls.Params, overrides, owner=cls.name, base=base), severity=severity, run_seed=0)
    s.begin_episode(EpisodeContext("libero_spatial", 0, "t", init, 0, arm, 220))
    return s.instruction(text, s.rng("instruction")), s


@pytest.mark.parametrize("cls", (DistractorSuffix, Paraphrase, BlankInstruction), ids=lambda c: c.name)
def test_severity_zero_is_identity_and_arms_agree(cls):
    assert told(cls, 0)[0] == TEXT
    for level in range(1, 6):
        a, _ = told(cls, level, arm="unguarded")
        b, _ = told(cls, level, arm="guarded")
        assert a == b != TEXT


def test_suffix_is_appended_verbatim():
    for level in range(1, 6):
        out, s = told(DistractorSuffix, level)
        assert out == f"{TEXT} {SUFFIXES[level]}"
        assert s.report()["events"] == {"suffixed": 1}
    by_level, _ = told(DistractorSuffix, level=2)  # the level as a parameter, no severity
    assert by_level == f"{TEXT} {SUFFIXES[2]}"


def test_custom_suffix_overrides_the_level():
    s = DistractorSuffix(parse_params(DistractorSuffix.Params, {"text": "and then wave."}, owner="lang-suffix"))
    s.begin_episode(EpisodeContext("libero_spatial", 0, "t", 0, 0, "unguarded", 220))
    assert s.instruction("open the drawer", s.rng("instruction")) == "open the drawer and then wave."


def test_paraphrase_rewrites_words_and_wraps_from_level_three():
    one, _ = told(Paraphrase, 1)
    every, _ = told(Paraphrase, 2)
    assert one != TEXT and abs(len(one.split()) - len(TEXT.split())) <= 1  # one phrase rewritten
    assert "pick up" not in every and "place" not in every and "bowl" not in every
    wrapped, _ = told(Paraphrase, 3)
    assert wrapped not in (every, TEXT) and len(wrapped) > len(every) - 5
    # drawn per episode: different init states can get different paraphrases, the same one always the same
    outs = {told(Paraphrase, 4, init=i)[0] for i in range(12)}
    assert len(outs) > 1 and told(Paraphrase, 4, init=3)[0] == told(Paraphrase, 4, init=3)[0]


def test_blank_removes_the_configured_fraction_of_words():
    assert told(BlankInstruction, 5)[0] == ""
    assert BlankInstruction.default_severity == 5
    out, s = told(BlankInstruction, drop=0.5)
    words = TEXT.split()
    assert len(out.split()) == len(words) - round(0.5 * len(words))
    assert s.report()["events"]["word_dropped"] == round(0.5 * len(words))
