"""LIBERO suites (and LIBERO-PRO variants) as rcrm-harness suite plugins."""
