"""Stressors: the built-in stressors (their channel bases are `harness.stressor`; `stress.base` re-exports them)."""
