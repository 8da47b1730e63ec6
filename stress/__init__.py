"""Stressors: the built-in stressors (their channel bases are `harness.interfaces.stressor`; `harness.stress.base` re-exports them)."""
