"""The gateway command on a terminal: its live status line and its log lines do not overwrite each
other, and the last status line shows the state reached.

``agvfmu gateway`` runs against the simulated rover with its standard streams on a pseudo-terminal
(so Rich sees a terminal and draws its live line); the bytes it writes are replayed through a small
terminal model (:class:`Screen`: the characters, carriage return, line feed, and the cursor and
erase sequences Rich uses), and the final screen, scrollback included, is what a person would see.
"""

import fcntl
import os
import re
import select
import struct
import subprocess
import sys
import termios
import time

import pytest

from agvfmu.core import Response
from agvfmu.mavlink.simrover import SimRoverOptions
from tests.helpers.loopback import LOOPBACK, free_port, rover_thread

GAINS = 'name = "field"\n[tracker]\nk1 = 0.5\nk2 = 1.0\nk3 = 4.0\nk4 = 3.0\n'
ROVER = SimRoverOptions(ready_delay=0.3, response=Response(speed_dead_time=0.1, yaw_dead_time=0.05))
COLUMNS, ROWS = 200, 50
LEVELS = ("DEBUG", "INFO", "WARNING", "ERROR", "CRITICAL")
LOG_LINE = re.compile(r"^(\[[^\]]*\]|\s+) (DEBUG|INFO|WARNING|ERROR|CRITICAL) +(?P<message>\S.*)$")
"""A line of Rich's log handler: the time (blank when it repeats), the level, the message."""
STATUS = re.compile(r"\bx_e .* y_e .* θ_e .* pose \d+ Hz")
"""The live status line (see ``agvfmu.cli.mavlink._status_line``)."""


class Screen:
    """A terminal of ``columns`` whose scrollback never ends: what the bytes leave on it.

    Printable characters overwrite at the cursor (wrapping at the right margin: :attr:`text` joins
    a wrapped line again); ``\\r``, ``\\n``,
    ``\\b``; CSI sequences: cursor up/down/forward/back/column (A B C D G), erase in line (K) and in
    display (J, from the cursor), styles (m) and private modes (``?25l``) without effect. Any other
    control sequence is refused, so a sequence the model does not know cannot pass unseen.
    """

    _CSI = re.compile(r"\x1b\[([?0-9;]*)([@-~])")
    _OSC = re.compile(r"\x1b\][^\x07\x1b]*(\x07|\x1b\\)")

    def __init__(self, columns: int) -> None:
        self.columns = columns
        self.lines: list[list[str]] = [[]]
        self.row = self.col = 0
        self.wrapped: set[int] = set()  # rows that go on from the row above (a line wider than the screen)

    def feed(self, text: str) -> None:
        i = 0
        while i < len(text):
            ch = text[i]
            if ch == "\x1b":
                match = self._CSI.match(text, i) or self._OSC.match(text, i)
                if match is None:
                    raise ValueError(f"unknown escape sequence {text[i : i + 8]!r}")
                if match.re is self._CSI:
                    self._csi(match.group(1), match.group(2))
                i = match.end()
                continue
            if ch == "\r":
                self.col = 0
            elif ch == "\n":
                self._move_to(self.row + 1)
            elif ch == "\b":
                self.col = max(0, self.col - 1)
            elif ch in "\x07\x0e\x0f":
                pass
            elif ch < " ":
                raise ValueError(f"unexpected control character {ch!r}")
            else:
                if self.col >= self.columns:
                    self._move_to(self.row + 1)
                    self.col = 0
                    self.wrapped.add(self.row)
                line = self.lines[self.row]
                line.extend(" " * (self.col - len(line) + 1))
                line[self.col] = ch
                self.col += 1
            i += 1

    def _move_to(self, row: int) -> None:
        self.row = max(0, row)
        while len(self.lines) <= self.row:
            self.lines.append([])

    def _csi(self, params: str, final: str) -> None:
        if params.startswith("?"):
            if final not in "hl":
                raise ValueError(f"unknown private sequence ESC[{params}{final}")
            return
        n = int(params.split(";")[0]) if params.split(";")[0] else None
        line = self.lines[self.row]
        if final == "m":
            return
        if final == "A":
            self._move_to(self.row - (n or 1))
        elif final == "B":
            self._move_to(self.row + (n or 1))
        elif final == "C":
            self.col += n or 1
        elif final == "D":
            self.col = max(0, self.col - (n or 1))
        elif final == "G":
            self.col = (n or 1) - 1
        elif final == "K":
            if not n:  # to the end of the line
                del line[self.col :]
            elif n == 1:  # to the cursor
                line[: self.col + 1] = " " * min(len(line), self.col + 1)
            else:
                line.clear()
        elif final == "J" and not n:
            del line[self.col :]
            del self.lines[self.row + 1 :]
        else:
            raise ValueError(f"unknown control sequence ESC[{params}{final}")

    @property
    def text(self) -> list[str]:
        """The lines (a wrapped one joined again), trailing blanks removed."""
        out: list[str] = []
        for row, line in enumerate(self.lines):
            if row in self.wrapped and out:
                out[-1] += "".join(line)
            else:
                out.append("".join(line))
        return [line.rstrip() for line in out]


def run_on_a_terminal(args: list[str], timeout: float = 60.0) -> tuple[int, bytes]:
    """``python -m agvfmu ARGS`` with stdin, stdout and stderr on one pseudo-terminal: (status, its bytes)."""
    master, slave = os.openpty()
    fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", ROWS, COLUMNS, 0, 0))
    env = dict(os.environ, TERM="xterm-256color", COLUMNS=str(COLUMNS), LINES=str(ROWS))
    for name in ("NO_COLOR", "FORCE_COLOR", "TTY_COMPATIBLE", "TTY_INTERACTIVE"):
        env.pop(name, None)
    process = subprocess.Popen(
        [sys.executable, "-m", "agvfmu", *args], stdin=slave, stdout=slave, stderr=slave, env=env,
        close_fds=True, start_new_session=True,
    )  # fmt: skip
    os.close(slave)
    output = bytearray()
    deadline = time.monotonic() + timeout
    try:
        while time.monotonic() < deadline:
            readable, _, _ = select.select([master], [], [], 0.2)
            if readable:
                try:
                    data = os.read(master, 65536)
                except OSError:  # EIO: every writer of the terminal has closed it
                    break
                if not data:
                    break
                output += data
            elif process.poll() is not None:
                break
        status = process.wait(timeout=max(0.1, deadline - time.monotonic()))
    finally:
        if process.poll() is None:
            process.kill()
            process.wait(timeout=10)
        os.close(master)
    return status, bytes(output)


@pytest.mark.realtime
def test_the_status_line_and_the_log_lines_do_not_overwrite_each_other(tmp_path):
    gains = tmp_path / "gains.toml"
    gains.write_text(GAINS)
    port = free_port()
    with rover_thread(f"tcpin:{LOOPBACK}:{port}", ROVER):
        status, output = run_on_a_terminal(
            ["gateway", "--connect", f"tcp:{LOOPBACK}:{port}", "--trajectory", "arc v=0.3 omega=0.2",
             "--duration", "3", "--arm", "--gains", str(gains)]
        )  # fmt: skip
    raw = output.decode("utf-8")
    assert status == 0, raw
    assert "\x1b[2K" in raw and raw.count("x_e ") > 20  # a live line, redrawn in place: it was a terminal
    screen = Screen(COLUMNS)
    screen.feed(raw)
    lines = [line for line in screen.text if line]
    # every log line written is on the screen, whole (the level tokens counted in the bytes written)
    written = len(re.findall(r"\x1b\[[0-9;]*m(?:" + "|".join(LEVELS) + r") *\x1b\[0m ", raw))
    logged = [LOG_LINE.match(line) for line in lines]
    messages = [m.group("message") for m in logged if m is not None]
    assert written > 10 and len(messages) == written, (written, lines)
    assert not any(STATUS.search(message) for message in messages)  # no status drawn into a log line
    for message in ("vehicle: system 1 component 1, type 10", "tracking", "stopping: tracked 3 s",
                    "leaving the vehicle HOLD (--on-exit hold)", "vehicle left HOLD"):  # fmt: skip
        assert message in messages, (message, lines)
    assert any(re.fullmatch(r"engaged at x=\S+ m, y=\S+ m, theta=\S+ rad \(relative\)", m) for m in messages)
    # the status line is there once (no frame of it left behind), after the log and before the end
    others = [line for line, m in zip(lines, logged, strict=True) if m is None]
    assert len(others) == 3, others
    final, finished, summary = others
    assert lines[-3:] == [final, finished, summary]
    assert STATUS.search(final) and final.startswith("stopped: tracked 3 s")
    assert " HOLD armed  x_e " in final  # the mode it was left in (its ACK said so), not GUIDED
    assert "v +0.00 m/s  ω +0.00 rad/s" in final and "(zero setpoints sent)" in final
    assert finished == "gateway finished: tracked 3 s (zero setpoints sent, vehicle HOLD)"
    assert summary.startswith('summary: {"reason": "tracked 3 s"')
