"""Guards: test-time verifiers wrapped around a backbone (RCRM-Guard and its baselines)."""
