"""The progress bar of a run: episodes done, success so far per arm, errors, ETA."""

from __future__ import annotations

import sys

from harness.results.records import EpisodeRecord


class Progress:
    def __init__(self, total: int, enabled: bool, arms: tuple[str, ...]) -> None:
        self.counts = {arm: [0, 0] for arm in arms}
        self.errors = 0
        self._bar = None
        if enabled and total:
            from tqdm import tqdm

            self._bar = tqdm(total=total, unit="ep", file=sys.stderr, dynamic_ncols=True, smoothing=0.1)

    def update(self, record: EpisodeRecord) -> None:
        succ, n = self.counts.setdefault(record.arm, [0, 0])
        self.counts[record.arm] = [succ + int(record.success), n + 1]
        self.errors += record.error is not None
        if self._bar is not None:
            parts = {arm[0].upper() if len(self.counts) > 1 else "success": f"{s}/{n}" for arm, (s, n) in self.counts.items()}
            if self.errors:
                parts["errors"] = str(self.errors)
            self._bar.set_postfix(parts, refresh=False)
            self._bar.update(1)

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()
            self._bar = None
