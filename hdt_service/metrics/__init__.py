"""Pure metrics (pose errors; FLOP counting lives beside them)."""
