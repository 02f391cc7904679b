"""hil/experiments."""
