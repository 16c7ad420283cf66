"""Pose-to-setpoint latency of the MAVLink gateway, and the highest pose rate it keeps up with.

Run: ``python -m agvfmu.tools.bench.gateway [--seconds S]``. Prints figures; passes or fails nothing.

A pose source in a separate process (so it does not share the gateway's interpreter) plays
an ArduPilot Rover in GUIDED, armed: HEARTBEAT at 1 Hz, COMMAND_ACKs, and LOCAL_POSITION_NED +
ATTITUDE pairs with equal ``time_boot_ms`` at the rate under test, over loopback UDP. The
gateway (the library's :class:`~agvfmu.mavlink.gateway.Gateway`, in this process) runs its
control at the pose rate. Two latencies:

* gateway: from the read of the pose's bytes to the setpoint written to the socket (what the
  gateway adds; measured inside it);
* wire: from the source sending the pose to the source receiving the setpoint (adds the two
  loopback hops and the source's own scheduling).

"Keeps up" at a rate: at least 98 % of the poses produce a pose-triggered setpoint and the
p99 gateway latency stays below one period (no backlog builds).
"""

from __future__ import annotations

import argparse
import math
import multiprocessing
import os
import platform
import select
import socket
import statistics
import sys
import time
from pathlib import Path

from ...mavlink.ardupilot import GUIDED
from ...mavlink.control import FMULaw, InProcessLaw
from ...mavlink.frames import ned_from_pose
from ...mavlink.gateway import Gateway, GatewayConfig
from ...mavlink.link import Link, mavlink
from ...mavlink.plan import make_plan

LOOPBACK = "127.0.0.1"


def free_port() -> int:
    """A UDP port on 127.0.0.1 that is free now."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        probe.bind((LOOPBACK, 0))
        return int(probe.getsockname()[1])


def pose_source(port: int, rate: float, seconds: float, results) -> None:  # type: ignore[no-untyped-def]
    """The vehicle side: poses at ``rate`` Hz for ``seconds``; puts (sent, wire latencies) in results."""
    link = Link(f"udpout:{LOOPBACK}:{port}", 1, 1)
    mav = link.mav
    h = 1.0 / rate
    start = time.monotonic()
    last_pose_sent = math.nan
    wire: list[float] = []
    sent = 0
    k = 0
    beats = 0
    end = start + seconds
    while True:
        now = time.monotonic()
        if now >= end:
            break
        if now >= start + beats:
            base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mavlink.MAV_MODE_FLAG_SAFETY_ARMED
            link.send(mav.heartbeat_encode(mavlink.MAV_TYPE_GROUND_ROVER, 3, base, GUIDED, 4))
            beats += 1
        due = start + 1.0 + k * h  # poses from 1 s on: the gateway has seen a heartbeat
        if now >= due:
            t = due - start
            theta = 0.2 * t
            ned = ned_from_pose(math.cos(theta), math.sin(theta), theta + math.pi / 2)
            stamp = int(t * 1000.0)
            link.send(mav.local_position_ned_encode(stamp, ned.north, ned.east, 0.0, 0.0, 0.0, 0.0))
            link.send(mav.attitude_encode(stamp, 0.0, 0.0, ned.yaw, 0.0, 0.0, -0.2))
            last_pose_sent = time.monotonic()
            sent += 1
            k += 1
            behind = math.floor((time.monotonic() - start - 1.0) / h) - k
            if behind > 0:  # the source itself cannot keep the rate: skip, do not burst
                k += behind
            continue
        readable, _, _ = select.select([link.fileno()], [], [], max(0.0, min(due, end) - now))
        if readable:
            for item in link.receive():
                kind = item.message.get_type()
                if kind == "COMMAND_LONG":
                    ack = mav.command_ack_encode(
                        item.message.command, mavlink.MAV_RESULT_ACCEPTED, 0, 0, 1, 191
                    )
                    link.send(ack)
                elif kind == "PARAM_REQUEST_READ":  # the limits the gateway waits for, as Rover answers
                    name = str(item.message.param_id).rstrip("\x00")
                    value = {"WP_SPEED": 2.0, "ATC_STR_RAT_MAX": 120.0}.get(name)
                    if value is not None:
                        link.send(
                            mav.param_value_encode(name.encode(), value, mavlink.MAV_PARAM_TYPE_REAL32, 2, 0)
                        )
                elif kind == "SET_POSITION_TARGET_LOCAL_NED" and not math.isnan(last_pose_sent):
                    wire.append(item.arrival - last_pose_sent)
    link.close()
    results.put((sent, wire))


def measure(rate: float, seconds: float, fmu: Path | None) -> dict[str, float]:
    port = free_port()
    plan = make_plan("arc v=0.2 omega=0.2")
    law = FMULaw(fmu, plan.scenario) if fmu else InProcessLaw(plan.scenario)
    context = multiprocessing.get_context("fork")
    results = context.Queue()
    config = GatewayConfig(rate=rate, pose_rate=rate, duration=seconds, pose_stale=max(0.5, 3.0 / rate))
    try:
        with Link(f"udpin:{LOOPBACK}:{port}", 1, 191) as link:
            source = context.Process(
                target=pose_source, args=(port, rate, seconds + 2.0, results), daemon=True
            )
            source.start()
            try:
                result = Gateway(link, plan, law, config).run()
                sent, wire = results.get(timeout=seconds + 30.0)
            finally:
                source.join(timeout=10.0)
                if source.is_alive():
                    source.kill()
    finally:
        law.close()
    lat = sorted(result.latencies)
    poses = int(round(seconds * rate))  # the poses that arrived while the gateway tracked
    p99 = lat[int(0.99 * (len(lat) - 1))] if lat else math.inf
    return {
        "rate": rate,
        "median_ms": statistics.median(lat) * 1e3 if lat else math.inf,
        "p99_ms": p99 * 1e3,
        "max_ms": lat[-1] * 1e3 if lat else math.inf,
        "wire_median_ms": statistics.median(wire) * 1e3 if wire else math.inf,
        "wire_p99_ms": sorted(wire)[int(0.99 * (len(wire) - 1))] * 1e3 if wire else math.inf,
        "served": len(lat) / poses if poses else 0.0,
        "source_rate": sent / (seconds + 1.0),
        "keeps_up": len(lat) >= 0.98 * poses and p99 < 1.0 / rate,
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=5.0, help="Tracking time per measurement, s.")
    parser.add_argument(
        "--fmu", type=Path, default=None, help="AGVTracker.fmu [default: build it in a temp dir]."
    )
    args = parser.parse_args()
    fmu = args.fmu
    if fmu is None:
        import tempfile

        from ...fmi.build import build_fmus

        fmu = build_fmus(Path(tempfile.mkdtemp(prefix="agvfmu_bench_")))["AGVTracker"]
    print(
        f"machine: {platform.platform()}, {platform.processor() or platform.machine()}, "
        f"{os.cpu_count()} CPUs, Python {platform.python_version()}"
    )
    print(f"{args.seconds:g} s per measurement, loopback UDP, pose source in its own process\n")
    columns = (
        "law",
        "pose Hz",
        "median ms",
        "p99 ms",
        "max ms",
        "wire med",
        "wire p99",
        "served",
        "source Hz",
    )
    widths = (11, 8, 11, 9, 9, 10, 10, 8, 10)
    header = "".join(
        f"{c:<{w}}" if i == 0 else f"{c:>{w}}" for i, (c, w) in enumerate(zip(columns, widths, strict=True))
    )
    print(header + "  keeps up")
    print("-" * (len(header) + 10))

    def show(name: str, row: dict[str, float]) -> None:
        cells = (row["rate"], row["median_ms"], row["p99_ms"], row["max_ms"], row["wire_median_ms"])
        text = f"{name:<11}{cells[0]:>8g}" + "".join(
            f"{v:>{w}.3f}" for v, w in zip(cells[1:], widths[2:6], strict=True)
        )
        text += f"{row['wire_p99_ms']:>10.3f}{row['served']:>8.1%}{row['source_rate']:>10.0f}"
        print(text + ("  yes" if row["keeps_up"] else "  NO"))
        sys.stdout.flush()

    for name, path in (("in-process", None), ("fmu", fmu)):
        for rate in (25.0, 100.0):
            show(name, measure(rate, args.seconds, path))
    print("\nhighest pose rate kept up with (in-process law, control at the pose rate):")
    best = None
    for rate in (200.0, 400.0, 800.0, 1600.0, 3200.0):
        row = measure(rate, args.seconds, None)
        show("in-process", row)
        if not row["keeps_up"]:
            break
        best = rate
    print(f"\nkeeps up to at least {best:g} Hz" if best else "\ndoes not keep up at 200 Hz")
    return 0


if __name__ == "__main__":
    sys.exit(main())
