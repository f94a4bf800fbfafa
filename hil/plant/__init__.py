"""hil.plant."""
