"""Keyboard teleoperation: key sources, the recording loop and the operator's display."""
