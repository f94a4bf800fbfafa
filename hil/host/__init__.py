"""hil.host."""
