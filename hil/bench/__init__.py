"""hil/bench."""
