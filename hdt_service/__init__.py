"""hdt: a perception-first human digital twin for human-robot collaboration."""

__version__ = "0.1.0"
