"""The gateway's fail-safe ends against the real autopilot: ArduPilot Rover SITL (skid steer).

Each test boots a fresh SITL (tests/helpers/sitl.py; skipped, saying why, without one), runs
``agvfmu gateway`` as a user does, in real time, and watches the vehicle itself from a second
MAVLink client on SERIAL1 (its own HEARTBEAT mode and its LOCAL_POSITION_NED speed): what the
autopilot did, not what the gateway believes it did.

- SIGINT while tracking: zero setpoints, HOLD (the gateway set GUIDED and armed it), exit 130 (128 + SIGINT).
- The link lost (the relay between the two stops forwarding the vehicle's messages): the gateway
  says "pose stale" and sends zeros; the vehicle stops well before its own 3 s GUIDED timeout.
- A pose jump (the relay moves one position 5 m): the run ends on the fault, the vehicle stops.
"""

from __future__ import annotations

import math
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from agvfmu.mavlink.link import Link, mavlink
from tests.helpers.loopback import packet, summary_of
from tests.helpers.sitl import Relay, sitl_vehicle

pytestmark = [pytest.mark.sitl, pytest.mark.realtime, pytest.mark.slow]

HOLD = mavlink.ROVER_MODE_HOLD
GUIDED = mavlink.ROVER_MODE_GUIDED


class Observer:
    """A second client on SERIAL1: the vehicle's mode, armed state and ground speed over time."""

    def __init__(self, url: str) -> None:
        self.link = Link(url, 246, 190)
        self.samples: list[tuple[float, float]] = []  # (monotonic s, ground speed m/s)
        self.modes: list[tuple[float, int, bool]] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        asked = -1.0
        while not self._stop.is_set():
            now = time.monotonic()
            if now - asked > 1.0:
                self.link.send(self.link.mav.heartbeat_encode(mavlink.MAV_TYPE_GCS, 8, 0, 0, 0))
                for msg_id in (mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED,):
                    self.link.send(mavlink.MAVLink_command_long_message(
                        1, 1, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0, msg_id, 50_000, 0, 0, 0, 0, 0))  # fmt: skip
                asked = now
            if self.link.wait(0.05):
                for item in self.link.receive():
                    msg = item.message
                    if msg.get_srcSystem() != 1 or msg.get_srcComponent() != 1:
                        continue
                    if msg.get_type() == "LOCAL_POSITION_NED":
                        self.samples.append((item.arrival, math.hypot(msg.vx, msg.vy)))
                    elif msg.get_type() == "HEARTBEAT":
                        armed = bool(msg.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
                        self.modes.append((item.arrival, int(msg.custom_mode), armed))

    def speed_after(self, t: float) -> list[float]:
        return [v for when, v in self.samples if when >= t]

    def moving_at(self, t: float, window: float = 0.3) -> float:
        near = [v for when, v in self.samples if abs(when - t) <= window]
        return max(near) if near else math.nan

    def stopped_by(self, t: float, below: float = 0.05) -> float | None:
        """The first time after ``t`` from which the speed stays below ``below`` (None if never)."""
        after = [(when, v) for when, v in self.samples if when >= t]
        for i, (when, _) in enumerate(after):
            if all(v < below for _, v in after[i:]):
                return when
        return None

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        self.link.close()


def _gateway(url: str, log: Path, *extra: str) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [sys.executable, "-m", "agvfmu", "gateway", "--connect", url, "--trajectory", "line v=0.6",
         "--duration", "0", "--arm", "--log", str(log), "--arm-timeout", "60", *extra],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip


def _wait_moving(observer: Observer, process: subprocess.Popen[str], timeout: float = 40.0) -> float:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        assert process.poll() is None, process.communicate()
        if observer.samples and observer.samples[-1][1] > 0.4:
            return time.monotonic()
        time.sleep(0.05)
    raise AssertionError("the vehicle never got going")


@pytest.fixture
def skid(tmp_path):
    with sitl_vehicle(tmp_path / "sitl") as sitl:
        observer = Observer(sitl.url1)
        try:
            yield sitl, observer
        finally:
            observer.close()


def test_sigint_stops_the_real_rover_and_leaves_it_in_hold(skid, tmp_path):
    sitl, observer = skid
    process = _gateway(sitl.url, tmp_path / "run.csv")
    try:
        _wait_moving(observer, process)
        time.sleep(3.0)
        interrupted = time.monotonic()
        process.send_signal(signal.SIGINT)
        out, err = process.communicate(timeout=20)
    finally:
        if process.poll() is None:
            process.kill()
    assert process.returncode == 130, err[-2000:]  # 128 + SIGINT, after stopping the vehicle
    summary = summary_of(out)
    assert summary["reason"] == "SIGINT" and summary["left_in"] == "HOLD", summary
    time.sleep(2.5)
    stopped = observer.stopped_by(interrupted)
    assert stopped is not None and stopped - interrupted < 2.5, observer.samples[-40:]
    assert observer.modes[-1][1] == HOLD


def _relay(port: int, rewrite) -> tuple[Relay, threading.Thread]:
    relay = Relay(port, rewrite=rewrite)
    thread = threading.Thread(target=relay.run, daemon=True)
    thread.start()
    return relay, thread


def test_the_link_lost_gives_zero_setpoints_and_the_real_rover_stops(skid, tmp_path):
    sitl, observer = skid
    state = {"cut": math.inf}

    def cut(msg, now):  # the vehicle's messages stop reaching the gateway; its commands still go
        return [] if now >= state["cut"] else None

    relay, thread = _relay(sitl.port0, cut)
    process = _gateway(relay.url, tmp_path / "run.csv", "--heartbeat-timeout", "2")
    try:
        _wait_moving(observer, process)
        time.sleep(3.0)
        state["cut"] = time.monotonic()
        time.sleep(4.0)
        cut_at = state["cut"]
        process.send_signal(signal.SIGINT)
        out, err = process.communicate(timeout=20)
    finally:
        if process.poll() is None:
            process.kill()
        relay.stop()
        thread.join(timeout=5)
    assert "zero setpoints: stopped: pose stale" in err, err[-3000:]
    stopped = observer.stopped_by(cut_at)
    # pose stale after 0.5 s, then Rover brakes from 0.6 m/s: well before its own 3 s timeout
    assert stopped is not None and stopped - cut_at < 2.5, observer.samples[-60:]


def test_a_pose_jump_ends_the_run_and_the_real_rover_stops(skid, tmp_path):
    sitl, observer = skid
    state = {"jump": math.inf, "done": False}

    def jump(msg, now):
        if msg.get_type() == "LOCAL_POSITION_NED" and now >= state["jump"] and not state["done"]:
            state["done"] = True
            moved = mavlink.MAVLink_local_position_ned_message(
                msg.time_boot_ms, msg.x + 5.0, msg.y, msg.z, msg.vx, msg.vy, msg.vz
            )
            return [(0.0, packet(moved))]
        return None

    relay, thread = _relay(sitl.port0, jump)
    process = _gateway(relay.url, tmp_path / "run.csv")
    try:
        _wait_moving(observer, process)
        time.sleep(2.0)
        state["jump"] = time.monotonic()
        out, err = process.communicate(timeout=30)
    finally:
        if process.poll() is None:
            process.kill()
        relay.stop()
        thread.join(timeout=5)
    assert process.returncode == 1 and "stopped: pose jumped" in err, err[-3000:]
    assert summary_of(out)["left_in"] == "HOLD"
    time.sleep(2.0)
    stopped = observer.stopped_by(state["jump"])
    assert stopped is not None and stopped - state["jump"] < 2.5, observer.samples[-60:]
