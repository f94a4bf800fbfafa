"""hil.servo_drive."""
