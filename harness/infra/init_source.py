"""Where an episode's initial scene comes from: the suite's official init states, or fresh seeded placements.

    --init 0-9            official init states 0..9 (LIBERO: the 50 per task every published number uses)
    --init fresh:100      100 fresh placements per task, seed 0
    --init fresh:100@7    the same count from seed 7

A fresh placement is what the suite's env does when no init state is set: LIBERO's reset samples every object
from the task's BDDL regions (and the fixtures from their ranges) with NumPy's global generator. Placement j of
task t is that reset with the generator seeded by `placement_seed(suite, t, j, seed)`, then taken as the episode's
init state, so both arms of a pair, a resume and another worker get the same scene. Fresh placements live in their
own index space: their records say `init_source: "fresh"` and the seed, their pair keys read `f<j>@<seed>` where
official ones read `i<j>`, so they can never be confused with (or paired against) official init states; an env
also refuses a placement that happens to equal an official state.

Anything that wants episodes the official evaluation never uses (calibration, demonstration export, data
collection) asks for `fresh:N` on the command line, or calls `placement(suite, task, j, seed)` for the env's
`reset` and `sample_states` for the init-state arrays themselves; `init_key` names one episode's scene for overlap
checks.
"""

from __future__ import annotations

import re
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any

from harness.errors import UsageError
from harness.infra.rng import stable_hash

OFFICIAL = "official"
FRESH = "fresh"
SOURCES = (OFFICIAL, FRESH)
_FRESH = re.compile(r"^\s*fresh\s*:\s*(\d+)\s*(?:@\s*(\d+)\s*)?$")
MAX_FRESH = 100_000


@dataclass(frozen=True)
class FreshPlacement:
    """The init state of a fresh placement, to be sampled by the env: reset with NumPy seeded by `seed`."""

    index: int
    seed: int


def is_fresh_spec(text: str | None) -> bool:
    return bool(text) and str(text).strip().startswith("fresh")


def parse_fresh(text: str) -> tuple[int, int]:
    """`"fresh:100"` -> (100, 0); `"fresh:100@7"` -> (100, 7). Raises `UsageError` with the accepted forms."""
    m = _FRESH.match(text)
    if not m:
        raise UsageError(f"--init {text!r}: fresh placements are given as fresh:N or fresh:N@SEED (e.g. fresh:100)")
    count = int(m.group(1))
    if not 1 <= count <= MAX_FRESH:
        raise UsageError(f"--init {text!r}: the count must be in 1..{MAX_FRESH}")
    return count, int(m.group(2) or 0)


def placement_seed(suite: str, task_id: int, index: int, seed: int) -> int:
    """NumPy's global seed for fresh placement `index` of a task (a 32-bit value, as `np.random.seed` takes)."""
    return int(stable_hash(f"fresh-placement|{suite}|{task_id}|{index}|{seed}", digits=8), 16)


def placement(suite: str, task_id: int, index: int, seed: int) -> FreshPlacement:
    """Fresh placement `index` of a task, ready for `TaskEnv.reset`."""
    return FreshPlacement(index, placement_seed(suite, task_id, index, seed))


def sample_states(suite: Any, task_id: int, indices: Iterable[int], seed: int = 0) -> list[Any]:
    """The init-state arrays of fresh placements (what an episode on them starts from), sampled on one env of the
    suite's task: the same arrays every time, whatever else that env ran."""
    if not getattr(suite, "fresh_placements", False):
        raise UsageError(f"suite {suite.name} cannot sample fresh placements")
    env = suite.make_env(task_id)
    try:
        out = []
        for j in indices:
            env.reset(placement(suite.name, task_id, j, seed), j)
            out.append(env.state())
        return out
    finally:
        env.close()


def init_token(source: str, index: int, seed: int | None) -> str:
    """The init part of a pair key: `i3` (official) or `f3@0` (fresh placement 3 of seed 0)."""
    return f"i{index}" if source == OFFICIAL else f"f{index}@{seed}"


def init_key(suite: str, task_id: int, source: str, index: int, seed: int | None) -> str:
    """One scene of one task, whatever the run: what a calibration and an evaluation must not share."""
    return f"{suite}|t{task_id}|{init_token(source, index, seed)}"


def describe(source: str, seed: int | None) -> dict[str, object]:
    """The manifest's protocol entry for the init source."""
    if source == OFFICIAL:
        return {"source": OFFICIAL}
    return {"source": FRESH, "seed": seed,
            "how": "the env's own reset with no init state (objects sampled from the task's BDDL regions), "
                   "NumPy seeded per placement by harness.infra.init_source.placement_seed"}
