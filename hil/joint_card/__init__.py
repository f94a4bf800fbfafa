"""hil.joint_card."""
