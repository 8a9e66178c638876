"""Key sources behind one interface, and the keymap that turns keys into joint moves and controls.

A key source yields normalised key names: single characters (``"u"``), or ``"right"``,
``"left"``, ``"esc"``. Sources: ``pynput`` (needs a display), ``terminal`` (raw key presses from the
controlling terminal: works over SSH and in tmux), ``gui`` (PyBullet GUI keyboard events) and
``file`` (a scripted key sequence).
"""

from __future__ import annotations

import os
import queue
import select
import sys
from dataclasses import dataclass, field
from pathlib import Path

#: ROBOTIS's OpenManipulator keyboard layout: joint -> (raise key, lower key).
DEFAULT_JOINT_KEYS: dict[int, tuple[str, str]] = {1: ("y", "h"), 2: ("u", "j"), 3: ("i", "k"), 4: ("o", "l")}
#: ROBOTIS's gripper keys (open, close), for tasks that drive the gripper.
DEFAULT_GRIPPER_KEYS: tuple[str, str] = ("g", "f")
#: Episode controls, as in lerobot-record (with letter aliases for terminals without arrows).
CONTROL_KEYS: dict[str, str] = {"right": "end", "n": "end", "left": "rerecord", "r": "rerecord", "esc": "stop", "q": "stop",
                                "space": "estop"}
#: The emergency stop (the real arm holds where it is and the session ends) and the operator's confirmation.
ESTOP_KEY, CONFIRM_KEYS = "space", ("enter", "c")


class KeySourceError(Exception):
    """No usable key source; the message says why and which flag to use."""


@dataclass
class KeyMap:
    """Keys to (joint, direction) moves and to episode controls; only active joints respond."""

    active_joints: tuple[int, ...]
    joint_keys: dict[int, tuple[str, str]] = field(default_factory=lambda: dict(DEFAULT_JOINT_KEYS))
    gripper: bool = False  # the task drives the gripper: its open and close keys respond
    gripper_keys: tuple[str, str] = DEFAULT_GRIPPER_KEYS

    @classmethod
    def parse(cls, active_joints: tuple[int, ...], spec: str | None, gripper: bool = False) -> "KeyMap":
        """``spec`` remaps joints: ``"2=w/s,3=e/d"`` (raise/lower keys per joint)."""
        km = cls(active_joints, gripper=gripper)
        if spec:
            for item in spec.split(","):
                try:
                    joint, keys = item.split("=")
                    up, down = keys.split("/")
                    km.joint_keys[int(joint)] = (up.strip(), down.strip())
                except ValueError:
                    raise ValueError(f"bad keymap entry {item!r}: write JOINT=UP/DOWN, e.g. 2=w/s") from None
        used = [k for j in active_joints for k in km.joint_keys[j]] + (list(km.gripper_keys) if gripper else [])
        clash = sorted({k for k in used if used.count(k) > 1 or k in CONTROL_KEYS})
        if clash:
            raise ValueError(f"keymap uses {', '.join(clash)} twice or for a control key: choose other keys")
        return km

    def lookup(self, key: str) -> tuple[str, int, float] | tuple[str, float] | tuple[str] | None:
        """("move", active index, +1/-1), ("gripper", +1 open / -1 close), (control,), or None for an
        unmapped key."""
        if key in CONTROL_KEYS:
            return (CONTROL_KEYS[key],)
        if self.gripper and key in self.gripper_keys:
            return ("gripper", 1.0 if key == self.gripper_keys[0] else -1.0)
        for i, joint in enumerate(self.active_joints):
            up, down = self.joint_keys[joint]
            if key == up:
                return ("move", i, 1.0)
            if key == down:
                return ("move", i, -1.0)
        return None

    def help(self) -> str:
        moves = "  ".join(f"joint{j} {self.joint_keys[j][0]}/{self.joint_keys[j][1]}" for j in self.active_joints)
        if self.gripper:
            moves += f"  gripper open {self.gripper_keys[0]} / close {self.gripper_keys[1]}"
        return f"{moves}   → or n: save episode   ← or r: re-record   Esc or q: save and stop   space: emergency stop"


class KeySource:
    """Interface: ``read(timeout)`` returns the next key name, or None if none came in time."""

    name = "base"

    def read(self, timeout: float | None = None) -> str | None:
        raise NotImplementedError

    def close(self) -> None:
        pass

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class FileKeySource(KeySource):
    """A scripted key sequence: whitespace-separated key names; ends with ``esc`` when exhausted."""

    name = "file"

    def __init__(self, path: Path | str) -> None:
        path = Path(path)
        if not path.exists():
            raise KeySourceError(f"keys file {path} does not exist")
        self.keys = path.read_text().split()
        self.pos = 0

    def read(self, timeout: float | None = None) -> str | None:
        if self.pos >= len(self.keys):
            return "esc"
        self.pos += 1
        return self.keys[self.pos - 1]


_ESCAPES = {"\x1b[C": "right", "\x1b[D": "left", "\x1bOC": "right", "\x1bOD": "left", "\x1b[A": "up", "\x1b[B": "down"}


class TerminalKeySource(KeySource):
    """Raw key presses from a terminal (the controlling one by default): no display needed."""

    name = "terminal"

    def __init__(self, fd: int | None = None) -> None:
        import termios
        import tty

        if fd is None:
            try:
                fd = os.open("/dev/tty", os.O_RDONLY)
            except OSError:
                raise KeySourceError("no controlling terminal for --keyboard terminal: run in a terminal, "
                                     "or use --source expert / --keys-file") from None
        self.fd = fd
        self._pending: list[str] = []
        self._termios = termios
        self._saved = termios.tcgetattr(fd)
        tty.setcbreak(fd)  # key by key, no echo; Ctrl-C still raises KeyboardInterrupt

    def _ready(self, timeout: float | None) -> bool:
        return bool(select.select([self.fd], [], [], timeout)[0])

    def _getch(self) -> str:
        if self._pending:
            return self._pending.pop(0)
        return os.read(self.fd, 1).decode(errors="ignore")

    def read(self, timeout: float | None = None) -> str | None:
        if not self._pending and not self._ready(timeout):
            return None
        ch = self._getch()
        if ch == "\x03":
            raise KeyboardInterrupt
        if ch in (" ", "\n", "\r"):
            return "space" if ch == " " else "enter"
        if ch != "\x1b":
            return ch.lower() if ch.strip() else None
        # an arrow is ESC [ C (or ESC O C); ESC followed by anything else, or by nothing, is Escape
        if not (self._pending or self._ready(0.05)):
            return "esc"
        second = self._getch()
        if second not in "[O":
            self._pending.insert(0, second)
            return "esc"
        third = self._getch() if (self._pending or self._ready(0.05)) else ""
        return _ESCAPES.get(ch + second + third)

    def close(self) -> None:
        try:
            self._termios.tcsetattr(self.fd, self._termios.TCSADRAIN, self._saved)
        except self._termios.error:  # the terminal is gone (hung up): nothing is left to restore
            pass


class PynputKeySource(KeySource):
    """Global key presses through pynput (needs an X display); imported only when used."""

    name = "pynput"

    def __init__(self, start: bool = True) -> None:
        try:
            from pynput import keyboard
        except Exception as e:  # pynput raises ImportError or its own errors without a display
            raise KeySourceError(f"pynput cannot read the keyboard here ({e}): use --keyboard terminal") from None
        self._keyboard = keyboard
        self._queue: queue.Queue[str] = queue.Queue()
        self._listener = keyboard.Listener(on_press=self.on_press) if start else None
        if self._listener is not None:
            self._listener.start()

    def on_press(self, key) -> None:
        """pynput's press handler: queue the key's normalised name."""
        if isinstance(key, self._keyboard.Key):
            if key.name in ("right", "left", "esc", "up", "down", "space", "enter"):
                self._queue.put(key.name)
        elif getattr(key, "char", None):
            self._queue.put(key.char.lower())

    def read(self, timeout: float | None = None) -> str | None:
        try:
            return self._queue.get(timeout=timeout)
        except queue.Empty:
            return None

    def close(self) -> None:
        if self._listener is not None:
            self._listener.stop()


class GuiKeySource(KeySource):
    """Key presses in the PyBullet GUI window (the env must run with ``render_mode='human'``).

    PyBullet reports every key triggered since the last poll at once; all are kept, in key-code
    order, so that two quick presses between polls are two commands. While the simulation steps,
    PyBullet sometimes drops a press's trigger and reports only its release (seen under Xvfb with
    keys typed 0.7 s apart: 2 of 7 presses); a release whose press was not seen counts as the press.
    """

    name = "gui"

    def __init__(self, env) -> None:
        from bc2rl.envs.bullet import p

        if env.unwrapped.render_mode != "human":
            raise KeySourceError("--keyboard gui needs the PyBullet window: add --gui (and a display)")
        self.client, self._p = env.unwrapped.client, p
        self._names = {p.B3G_RIGHT_ARROW: "right", p.B3G_LEFT_ARROW: "left", p.B3G_UP_ARROW: "up",
                       p.B3G_DOWN_ARROW: "down", 27: "esc", 32: "space", 13: "enter", p.B3G_RETURN: "enter"}
        self._pending: list[str] = []
        self._down: set[int] = set()  # keys whose press was seen and whose release was not

    def _name(self, code: int) -> str | None:
        return self._names.get(code, chr(code).lower() if 32 < code < 127 else None)

    def _presses(self, events: dict[int, int]) -> list[str]:
        """The presses in one poll's events (key code → PyBullet's state flags)."""
        p, out = self._p, []
        for code, state in sorted(events.items()):
            pressed = bool(state & p.KEY_WAS_TRIGGERED) or (code not in self._down and bool(state & (p.KEY_IS_DOWN | p.KEY_WAS_RELEASED)))
            if state & p.KEY_WAS_RELEASED:
                self._down.discard(code)
            elif pressed or state & p.KEY_IS_DOWN:
                self._down.add(code)
            if pressed and (name := self._name(code)):
                out.append(name)
        return out

    def read(self, timeout: float | None = None) -> str | None:
        import time

        end = None if timeout is None else time.monotonic() + timeout
        while not self._pending:
            self._pending = self._presses(self.client.getKeyboardEvents())
            if self._pending:
                break
            if end is not None and time.monotonic() >= end:
                return None
            time.sleep(0.01)
        return self._pending.pop(0)


def has_display() -> bool:
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")) or sys.platform in ("darwin", "win32")


def open_key_source(kind: str, env=None) -> KeySource:
    """The key source called ``kind`` (``auto``, ``pynput``, ``terminal``, ``gui``)."""
    if kind == "auto":
        if has_display():
            try:
                return PynputKeySource()
            except KeySourceError:
                pass
        if sys.stdin.isatty() or os.path.exists("/dev/tty"):
            try:
                return TerminalKeySource()
            except (KeySourceError, OSError):
                pass
        raise KeySourceError("no keyboard available (no display and no terminal): use --keyboard terminal in a "
                             "terminal, or --source expert / --keys-file F for headless recording")
    if kind == "pynput":
        return PynputKeySource()
    if kind == "terminal":
        return TerminalKeySource()
    if kind == "gui":
        return GuiKeySource(env)
    raise KeySourceError(f"unknown keyboard {kind!r}: choose auto, pynput, terminal or gui")
