"""One executed chunk of one episode, as the ReST loop learns from it."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Transition:
    """A decision the guard saw executed: where (context key, step), what it looked like (the neural channel's
    feature row of the executed chunk, the value channel's predicted next state), and how its episode ended."""

    round: int
    episode: str  # the episode's identity (pair key and arm): held-out splits are by episode, never by transition
    step: int  # policy step at the query
    context: str  # context key, e.g. "t3|closed|b2"
    features: np.ndarray
    next_state: np.ndarray
    steps_to_end: int  # policy steps from this decision to the episode's end
    success: bool  # the episode's terminal outcome
    error: bool = False  # the episode ended in an exception (not an outcome of the policy)
