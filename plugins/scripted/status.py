"""What a skill did on one query, for diagnostics (`Scripted.last_status`)."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass
class Status:
    phase: str
    note: str = ""
