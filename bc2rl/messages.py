"""One-line messages: what the user sees of a fault is a single line naming it and the fix."""

from __future__ import annotations


def first_line(reason: BaseException | str) -> str:
    """The first non-blank line of ``reason`` (an exception's message, or a text); for an exception with
    none, its type's name. LeRobot's and dynamixel-sdk's messages often run over several lines."""
    text = str(reason).strip()
    line = next((ln.strip() for ln in text.splitlines() if ln.strip()), "")
    return line or (type(reason).__name__ if isinstance(reason, BaseException) else "")
