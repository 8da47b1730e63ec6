"""rcrm-harness: paired, guarded/unguarded evaluation of robot policies on the official LIBERO protocol."""

__version__ = "0.1.0"
