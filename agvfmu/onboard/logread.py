"""The onboard script's log read back: dataflash messages -> the gateway's CSV columns -> its figure.

The script writes its rows with ``logger:write`` into the autopilot's dataflash log (the
messages of :data:`~.script.MESSAGES`); :func:`read_dataflash` reads them with pymavlink's
``DFReader``, :func:`runs_from_records` joins each tick's four messages into one row of the
gateway's ``--log`` columns (:data:`~agvfmu.mavlink.flightlog.LOG_COLUMNS`) and adds the
reference at the measured pose's own instant and the error there (:data:`POSE_COLUMNS`), and
:func:`write_csv` / :func:`plot_run` write the CSV and draw it with
:mod:`agvfmu.tools.plotting`.

How a row pairs up (as in the gateway's log): ``time`` is the reference time the law was given
(s since the run started, the prediction's ``lead`` included), ``x_ref .. domega_ref`` the
reference at that instant, ``x, y, theta`` the pose measured at ``time - lead``, ``x_law,
y_law, theta_law`` the pose the law was given (predicted to ``time``), ``x_e, y_e, theta_e``
the law's errors (between those two); ``time_pose`` is the measured pose's own instant and
``x_ref_pose .. theta_error_pose`` the reference there and the measured pose's error against it
(the error the vehicle really has), as in the gateway's log; ``x_e_pose .. theta_e_pose`` that
error in the law's own transform. ``wall_time`` is the autopilot's clock (s since boot),
``pose_age`` 0 (the pose is read where it is estimated), ``v, omega`` not known (nan).
"""

from __future__ import annotations

import contextlib
import csv
import importlib
import io
import math
import os
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..errors import AgvfmuError
from ..mavlink.ardupilot import mode_name
from ..mavlink.flightlog import LOG_COLUMNS, heading_error
from .script import CAUSES, MESSAGES, TRACKING

__all__ = [
    "POSE_COLUMNS", "ONBOARD_COLUMNS", "OnboardRun", "read_dataflash", "runs_from_records", "write_csv",
    "plot_run", "import_pymavlink", "state_text", "run_errors",
]  # fmt: skip

POSE_COLUMNS = (
    "time_pose", "x_ref_pose", "y_ref_pose", "theta_ref_pose", "error_pose", "theta_error_pose",
    "x_e_pose", "y_e_pose", "theta_e_pose",
)  # fmt: skip
"""The reference at the measured pose's own instant (s, m, m, rad) and that pose's error there:
the gateway log's (distance m, heading error rad = theta - theta_ref_pose), then the law's own
error transform of it (``x_e_pose, y_e_pose`` m in the reference's frame, ``theta_e_pose`` rad)."""

ONBOARD_COLUMNS = LOG_COLUMNS + tuple(c for c in POSE_COLUMNS if c not in LOG_COLUMNS)
"""The CSV of ``agvfmu onboard log``: the gateway's ``--log`` columns (the same names, the same
meaning), then the law's error transform at the pose's instant (``x_e_pose .. theta_e_pose``)."""

_NAMES = {m.name for m in MESSAGES}
_NAN = math.nan


def import_pymavlink(name: str) -> Any:
    """``pymavlink.NAME`` (DFReader, mavftp), imported without the side effect of mavutil's import.

    Both import ``mavutil``, which sets ``MAVLINK_DIALECT`` (and may read ``MAVLINK20``) in the
    process's environment; the environment is restored, so nothing else this process starts
    inherits a dialect it did not ask for.
    """
    saved = {key: os.environ.get(key) for key in ("MAVLINK_DIALECT", "MAVLINK20")}
    os.environ.setdefault("MAVLINK_DIALECT", "ardupilotmega")
    try:
        return importlib.import_module(f"pymavlink.{name}")
    finally:
        for key, value in saved.items():
            if value is None:
                os.environ.pop(key, None)
            else:
                os.environ[key] = value


_DATAFLASH_HEAD = b"\xa3\x95"  # every dataflash message starts with these two bytes


def read_dataflash(path: Path) -> Iterator[tuple[str, dict[str, Any]]]:
    """The script's messages in a dataflash log (``.BIN``), in order: (name, fields with TimeUS).

    Raises
    ------
    AgvfmuError
        The file is not a dataflash log.
    """
    try:
        with path.open("rb") as stream:
            head = stream.read(2)
    except OSError as error:
        raise AgvfmuError(f"{path}: cannot read it ({error.strerror or error})") from None
    if head != _DATAFLASH_HEAD:
        raise AgvfmuError(f"{path}: not a dataflash log (.BIN): it does not start with a log message")
    dfreader = import_pymavlink("DFReader")
    noise = io.StringIO()  # DFReader prints each bad header it skips (a log cut by a power loss has some)
    with contextlib.redirect_stdout(noise):
        log = dfreader.DFReader_binary(str(path), zero_time_base=True)
    try:
        while True:
            with contextlib.redirect_stdout(noise):
                message = log.recv_match(type=sorted(_NAMES))
            if message is None:
                return
            yield message.get_type(), message.to_dict()
    finally:
        log.close()


def state_text(code: int, a: float = _NAN, b: float = _NAN) -> str:
    """The state of a log row: ``tracking``, or ``stopped: TEXT`` with the stop's numbers."""
    if code == TRACKING:
        return "tracking"
    found = next((c for c in CAUSES if c.code == code), None)
    if found is None:
        return f"stopped: cause {code}"
    if found.key == "mode":
        return "stopped: " + found.text % mode_name(int(a) if math.isfinite(a) else None)
    return "stopped: " + found.text % (a, b)[: found.text.count("%")]


@dataclass
class OnboardRun:
    """One run of the script read from its log: its header (AGVR) and its rows (ONBOARD_COLUMNS)."""

    run: int
    header: dict[str, float] = field(default_factory=dict)
    rows: list[dict[str, Any]] = field(default_factory=list)

    @property
    def tracking(self) -> list[dict[str, Any]]:
        return [r for r in self.rows if r["state"] == "tracking"]

    @property
    def stop(self) -> str | None:
        """The state of the run's stop row (``stopped: ...``), None if it has none."""
        stops = [r["state"] for r in self.rows if r["state"] != "tracking"]
        return stops[-1] if stops else None


def _tracking_row(parts: dict[str, dict[str, Any]]) -> dict[str, Any]:
    t, c, e, m = parts["AGVT"], parts["AGVC"], parts["AGVE"], parts["AGVM"]
    return {
        "time": t["T"], "x_ref": t["XR"], "y_ref": t["YR"], "theta_ref": t["HR"], "v_ref": t["VR"],
        "omega_ref": t["WR"], "x": t["X"], "y": t["Y"], "theta": t["H"], "x_e": e["XE"], "y_e": e["YE"],
        "theta_e": e["HE"], "v_cmd": c["VC"], "omega_cmd": c["WC"], "omega_left": c["WL"],
        "omega_right": c["WW"], "saturated": float(c["Sa"]), "v": _NAN, "omega": _NAN, "dv_ref": c["DV"],
        "domega_ref": c["DW"], "v_sp": c["VS"], "yaw_rate_sp": c["YS"], "pose_age": 0.0,
        "state": state_text(int(t["St"])), "wall_time": t["TimeUS"] * 1e-6, "x_law": e["XL"],
        "y_law": e["YL"], "theta_law": e["HL"], "lead": e["Ld"], "time_pose": m["TM"], "x_ref_pose": m["XM"],
        "y_ref_pose": m["YM"], "theta_ref_pose": m["HM"], "error_pose": math.hypot(m["EX"], m["EY"]),
        "theta_error_pose": heading_error(t["H"], m["HM"]), "x_e_pose": m["EX"], "y_e_pose": m["EY"],
        "theta_e_pose": m["EH"],
    }  # fmt: skip


def _stop_row(s: dict[str, Any]) -> dict[str, Any]:
    row: dict[str, Any] = dict.fromkeys(ONBOARD_COLUMNS, _NAN)
    row.update(
        x=s["X"], y=s["Y"], theta=s["H"], v_sp=0.0, yaw_rate_sp=0.0, pose_age=0.0, saturated=0.0,
        state=state_text(int(s["St"]), s["A"], s["B"]), wall_time=s["TimeUS"] * 1e-6,
    )  # fmt: skip
    return row


def runs_from_records(records: Iterable[tuple[str, dict[str, Any]]]) -> list[OnboardRun]:
    """The runs in a stream of the script's messages, each tick's four joined into one row.

    A tick whose four messages are not all there (the log cut mid-tick) is left out.
    """
    runs: dict[int, OnboardRun] = {}
    pending: dict[tuple[int, int], dict[str, dict[str, Any]]] = {}

    def run_of(number: int) -> OnboardRun:
        return runs.setdefault(number, OnboardRun(number))

    for name, fields in records:
        number = int(fields["R"])
        if name == "AGVR":
            run_of(number).header = {k: v for k, v in fields.items() if k != "mavpackettype"}
        elif name == "AGVS":
            run_of(number).rows.append(_stop_row(fields))
        elif name in ("AGVT", "AGVC", "AGVE", "AGVM"):
            key = (number, int(fields["N"]))
            parts = pending.setdefault(key, {})
            parts[name] = fields
            if len(parts) == 4:
                run_of(number).rows.append(_tracking_row(parts))
                del pending[key]
    return [runs[n] for n in sorted(runs)]


def write_csv(run: OnboardRun, path: Path) -> Path:
    """The run's rows as a CSV of :data:`ONBOARD_COLUMNS` (numbers with ``repr``: they read back exactly)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("w", newline="", encoding="utf-8") as stream:
        writer = csv.writer(stream)
        writer.writerow(ONBOARD_COLUMNS)
        for row in run.rows:
            writer.writerow([row[c] if c == "state" else repr(float(row[c])) for c in ONBOARD_COLUMNS])
    return path


def run_errors(run: OnboardRun, after: float) -> dict[str, float]:
    """The position error at each measured pose's own instant after ``after`` s of the run: max, RMS (m)."""
    errors = [math.hypot(r["x_e_pose"], r["y_e_pose"]) for r in run.tracking if r["time_pose"] >= after]
    if not errors:
        return {"max": _NAN, "rms": _NAN, "samples": 0.0}
    return {
        "max": max(errors), "rms": math.sqrt(sum(e * e for e in errors) / len(errors)),
        "samples": float(len(errors)),
    }  # fmt: skip


def plot_run(run: OnboardRun, path: Path, title: str = "") -> Path:
    """The run's figure (the gateway log's: its tracking rows against reference time, its stop marked)."""
    import numpy as np

    from ..mavlink.frames import omega_from_yaw_rate
    from ..sim.simulation import COLUMNS, SimulationResult
    from ..tools.plotting import Sent, Stop, plot_result

    rows = run.tracking
    if not rows:
        raise AgvfmuError(f"run {run.run} has no tracking rows to draw")
    data = np.array([[float(r[c]) for c in COLUMNS] for r in rows])
    result = SimulationResult(f"onboard-run-{run.run}", data, data[:, COLUMNS.index("saturated")] > 0.5, None)
    sent = Sent(
        np.array([r["v_sp"] for r in rows]), np.array([omega_from_yaw_rate(r["yaw_rate_sp"]) for r in rows])
    )
    stops = tuple(
        Stop(rows[-1]["time"], float(r["x"]), float(r["y"]), r["state"])
        for r in run.rows
        if r["state"] != "tracking"
    )
    head = title or f"onboard run {run.run}"
    return plot_result(result, path, head, stops=stops, sent=sent, time_label="reference time t [s]")
