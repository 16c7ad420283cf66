"""Figures: PNG files of the size asked for, drawn without touching matplotlib's global state;
the panels an engineer expects (read back from the PNG and from the figure's own artists); and
``agvfmu plot``, which redraws the figure from a simulate CSV or a gateway log."""

import csv
import dataclasses
import math
import struct
import subprocess
import sys

import numpy as np
import pytest
from matplotlib.image import imread

from agvfmu.core import Gains, body_velocity, track
from agvfmu.mavlink.ardupilot import Setpoint
from agvfmu.mavlink.flightlog import FlightLog
from agvfmu.mavlink.frames import Pose, yaw_rate_from_omega
from agvfmu.sim.scenarios import load_scenario
from agvfmu.sim.simulation import Recorder, simulate
from agvfmu.tools.plotting import (
    DPI,
    GATEWAY,
    SIMULATE,
    path_limits,
    plot_result,
    read_run_csv,
    result_figure,
    save_png,
)

AGVFMU = [sys.executable, "-m", "agvfmu"]
CSV_COLUMNS = (
    "time,x_ref,y_ref,theta_ref,v_ref,omega_ref,x,y,theta,x_e,y_e,theta_e,v_cmd,omega_cmd,"
    "omega_left,omega_right,saturated,v,omega"
).split(",")
TAB_RED = np.array([214, 39, 40]) / 255.0
SHADE = 1.0 - 0.12 * (1.0 - TAB_RED)  # the saturated intervals: tab:red at alpha 0.12 on white


def _png_size(path):
    header = path.read_bytes()[:24]
    assert header[:8] == b"\x89PNG\r\n\x1a\n" and header[12:16] == b"IHDR"
    return struct.unpack(">II", header[16:24])


def _limited_toml(folder, stop_time=6.0):
    """paper-circle with a wheel limit that acts in the transient and a lagging plant."""
    text = (load_scenario("paper-circle").title, stop_time)
    path = folder / "circle-limited.toml"
    path.write_text(
        f'name = "circle-limited"\ntitle = "{text[0]}, wheels limited"\n'
        f"[experiment]\nstop_time = {text[1]}\nstep = 0.01\n"
        "[reference]\nx_ref0 = 1.0\ny_ref0 = 0.0\ntheta_ref0_deg = 90.0\nv_ref0 = 0.2\nomega_ref0 = 0.2\n"
        "[vehicle]\nwheel_radius = 0.1\ntrack_width = 0.5\n"
        "[tracker]\nk1 = 1.4\nk2 = 1.4\nk3 = 25.0\nk4 = 5.0\nwheel_speed_max = 15.0\n"
        "[plant]\nx0 = 0.5\ny0 = 0.3\ntheta0_deg = 120.0\nwheel_lag = 0.05\n",
        encoding="utf-8",
    )
    return path


def _axes(fig):
    path_ax, errors_ax, v_ax, omega_ax, wheels_ax, log_ax = fig.axes[:6]
    assert path_ax.get_title().startswith("path") and errors_ax.get_title().startswith("pose error")
    assert v_ax.get_ylabel() == "v [m/s]" and omega_ax.get_ylabel() == "ω [rad/s]"
    assert wheels_ax.get_ylabel() == "wheel speed [rad/s]" and log_ax.get_yscale() == "log"
    return path_ax, errors_ax, v_ax, omega_ax, wheels_ax, log_ax


def _line(ax, label):
    found = [line for line in ax.get_lines() if line.get_label() == label]
    assert found, (label, [line.get_label() for line in ax.get_lines()])
    return found[0]


def _region(image, fig, ax, inset=4):
    """The PNG pixels inside the axes' frame (inset by a few pixels)."""
    box = ax.get_position()
    height, width = image.shape[:2]
    top, bottom = round((1.0 - box.y1) * height) + inset, round((1.0 - box.y0) * height) - inset
    left, right = round(box.x0 * width) + inset, round(box.x1 * width) - inset
    return image[top:bottom, left:right, :3]


def _near(pixels, colour, tolerance=0.01):
    return int((np.abs(pixels - colour).max(axis=-1) < tolerance).sum())


@pytest.mark.slow
def test_plot_result_writes_a_png_of_the_documented_size(tmp_path):
    run = simulate(load_scenario("paper-circle"), 0.01, 2.0)
    path = plot_result(run, tmp_path / "figures" / "circle.png", "a title")
    assert path == tmp_path / "figures" / "circle.png"
    assert _png_size(path) == (1320, 1375)  # 12 x 12.5 inches at 110 dpi
    assert path.stat().st_size > 20_000  # six panels of curves, not an empty canvas


@pytest.mark.slow
def test_drawing_selects_no_backend_and_leaves_no_pyplot_figure(tmp_path):
    code = (
        "import os, sys; os.environ['MPLBACKEND'] = 'svg'\n"
        "import matplotlib; before = matplotlib.get_backend().lower()\n"
        "from pathlib import Path\n"
        "from agvfmu.sim.scenarios import load_scenario\n"
        "from agvfmu.sim.simulation import simulate\n"
        "from agvfmu.tools.plotting import plot_result\n"
        f"plot_result(simulate(load_scenario('paper-circle'), 0.01, 1.0), Path({str(tmp_path / 'a.png')!r}))\n"
        "assert matplotlib.get_backend().lower() == before, matplotlib.get_backend()\n"
        "assert 'matplotlib.pyplot' not in sys.modules or not sys.modules['matplotlib.pyplot'].get_fignums()\n"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert (tmp_path / "a.png").is_file()


@pytest.mark.slow
def test_the_figure_of_a_run_the_wheel_limit_acts_on(tmp_path):
    """CSV columns, then the PNG (every panel drawn, the limit and the saturated intervals in
    it) and the figure's artists: commanded, applied and actual v and omega, the settling
    band and times, the limit, and the title's gains."""
    scenario = load_scenario(_limited_toml(tmp_path))
    csv_path = tmp_path / "run.csv"
    run = simulate(scenario, recorder=lambda total: Recorder(scenario.name, total, csv_path))
    with csv_path.open(newline="") as stream:
        rows = list(csv.reader(stream))
    assert rows[0] == CSV_COLUMNS and len(rows) == 602
    data = np.array(rows[1:], dtype=float)
    saturated = data[:, CSV_COLUMNS.index("saturated")]
    assert set(saturated) == {0.0, 1.0}  # the limit acts for a while, not throughout
    wheels = np.abs(data[:, [CSV_COLUMNS.index("omega_left"), CSV_COLUMNS.index("omega_right")]]).max(axis=1)
    assert np.allclose(wheels[saturated == 1.0], 15.0) and (wheels[saturated == 0.0] <= 15.0).all()
    assert np.isfinite(data[:, CSV_COLUMNS.index("v")]).all()

    fig = result_figure(run, scenario=scenario)
    png = save_png(fig, tmp_path / "run.png", DPI)
    image = imread(png)
    assert image.shape[:2] == (1375, 1320)
    path_ax, errors_ax, v_ax, omega_ax, wheels_ax, log_ax = _axes(fig)
    for ax in (path_ax, errors_ax, v_ax, omega_ax, wheels_ax, log_ax):
        pixels = _region(image, fig, ax)
        coloured = (pixels.max(axis=-1) - pixels.min(axis=-1)) > 0.3  # curves, not grid or text
        assert pixels.std() > 0.02 and coloured.sum() > 500, (ax.get_title(), coloured.sum())
    for ax in (v_ax, omega_ax, wheels_ax):  # limit drawn, saturated intervals shaded
        assert _near(_region(image, fig, ax), TAB_RED, 0.2) > 200, ax.get_title()
        assert _near(_region(image, fig, ax), SHADE) > 2000, ax.get_title()
    assert _near(_region(image, fig, errors_ax), SHADE) < 50  # no shading where there is no limit

    t = run["time"]
    applied_v, applied_omega = body_velocity(
        run["omega_left"], run["omega_right"], scenario.tracker_vehicle()
    )
    for ax, which, applied, bound in ((v_ax, "v", applied_v, 1.5), (omega_ax, "omega", applied_omega, 6.0)):
        assert np.array_equal(_line(ax, "commanded (law)").get_ydata(), run[f"{which}_cmd"])
        assert np.array_equal(_line(ax, "applied (after the limit)").get_ydata(), applied)
        assert np.array_equal(_line(ax, "plant's actual").get_ydata(), run[which])
        limit = [line for line in ax.get_lines() if line.get_label().startswith("limit ")]
        assert limit and math.isclose(limit[0].get_ydata()[0], bound), [line.get_label() for line in ax.lines]
    sat = run.saturated
    assert (np.abs(applied_v[sat]) < np.abs(run["v_cmd"][sat]) - 1e-9).all()  # the limit really cut v
    assert not np.allclose(applied_v, run["v"])  # the lagging plant is not the command
    wheel_limit = _line(wheels_ax, "limit ±15 rad/s")
    assert math.isclose(wheel_limit.get_ydata()[0], 15.0)

    m = run.metrics()
    for name, when in (("x_e", m.settling_x), ("y_e", m.settling_y), ("θ_e", m.settling_theta)):
        assert 0.5 < when < 6.0
        marker = _line(errors_ax, f"{name} settles at {when:.2f} s")
        assert marker.get_xdata()[0] == when
        assert f" {name} {when:.2f} s " in [text.get_text() for text in errors_ax.texts]
    assert np.array_equal(_line(errors_ax, "x_e [m]").get_xdata(), t)
    (band,) = [p for p in errors_ax.patches if p.get_label() == "settling band ±0.02 (m, rad)"]
    assert (band.get_y(), band.get_height()) == (-0.02, 0.04)
    title = fig.get_suptitle()
    assert title.startswith("circle-limited: Paper section 5.2")
    assert "k1 = 1.4, k2 = 1.4, k3 = 25, k4 = 5" in title and "wheel limit ±15 rad/s" in title


def test_a_tuned_scenario_shows_its_own_name_and_gains():
    scenario = load_scenario("paper-circle")
    tuned = dataclasses.replace(
        scenario.replace(tracker={"k1": 2.5, "k2": 0.75, "k3": 12.125, "k4": 3.0}), name="paper-circle-tuned"
    )
    run = simulate(tuned, 0.02, 1.0)
    title = result_figure(run, scenario=tuned).get_suptitle()
    assert title.splitlines()[0] == f"paper-circle-tuned: {scenario.title}"
    assert "k1 = 2.5, k2 = 0.75, k3 = 12.12, k4 = 3" in title and "no wheel limit" in title
    assert Gains(2.5, 0.75, 12.125, 3.0) == tuned.gains()


@pytest.mark.slow
def test_the_path_of_a_straight_line_is_not_a_strip_and_its_legend_is_outside():
    run = simulate(load_scenario("straight-line"), 0.05, 20.0)
    fig = result_figure(run, scenario=load_scenario("straight-line"))
    fig.canvas.draw()
    path_ax = _axes(fig)[0]
    x_span, y_span = np.ptp(path_ax.get_xlim()), np.ptp(path_ax.get_ylim())
    assert 1 / 3 < x_span / y_span < 3, (x_span, y_span)
    assert path_ax.get_aspect() == 1.0  # equal axes: a metre is a metre both ways
    box = path_ax.get_window_extent()
    assert math.isclose(box.width / box.height, x_span / y_span, rel_tol=0.02)
    x0, x1 = path_ax.get_xlim()
    y0, y1 = path_ax.get_ylim()
    for x, y in ((run["x"], run["y"]), (run["x_ref"], run["y_ref"])):
        assert x0 < x.min() and x.max() < x1 and y0 < y.min() and y.max() < y1
    for ax in fig.axes[:6]:  # every legend lies outside its axes, under them
        legend = ax.get_legend().get_window_extent()
        assert legend.y1 < ax.get_window_extent().y0, ax.get_title()
    (lx0, lx1), (ly0, ly1) = path_limits(np.array([0.0, 10.0]), np.array([0.0, 0.0]))
    assert lx0 < 0.0 and lx1 > 10.0 and ly1 - ly0 >= 0.5 * (lx1 - lx0)


def test_a_diverged_run_is_marked_and_never_settles(tmp_path):
    scenario = load_scenario("paper-circle")
    csv_path = tmp_path / "diverged.csv"
    run = simulate(scenario, step=0.5, recorder=lambda total: Recorder(scenario.name, total, csv_path))
    assert run.diverged_at is not None
    back = read_run_csv(csv_path)
    assert back.kind == SIMULATE and back.result.diverged_at == run.diverged_at
    fig = result_figure(back.result, scenario=scenario)
    assert f"DIVERGED at t = {run.diverged_at:.3f} s" in fig.get_suptitle()
    for ax in _axes(fig)[1:]:
        assert _line(ax, f"diverged at t = {run.diverged_at:.3f} s").get_xdata()[0] == run.diverged_at
    errors_ax = _axes(fig)[1]
    assert {"x_e never settles", "y_e never settles", "θ_e never settles"} <= {
        line.get_label() for line in errors_ax.get_lines()
    }


def _gateway_log(path, scenario, h=0.04):
    """A log as the gateway writes it: waiting, tracking, a stop (pose stale) with the reference
    clock held, tracking again, the final stop; the law and plant are the core's."""
    reference, gains, vehicle = scenario.make_reference(), scenario.gains(), scenario.tracker_vehicle()
    plant = scenario.make_plant()
    now, t = 100.0, 0.0
    stops = []
    with FlightLog(path) as log:
        for _ in range(3):
            log.write(now, "waiting: mode MANUAL, not GUIDED", None, math.inf)
            now += h
        for phase in range(2):
            for _ in range(50):
                ref = reference.sample(t)
                pose = Pose(*plant.measured_pose)
                out = track(ref, *pose, gains, vehicle)
                v, omega = body_velocity(out.omega_left, out.omega_right, vehicle)
                log.write(now, "tracking", pose, 0.01, t, ref, out, Setpoint(v, yaw_rate_from_omega(omega)))
                plant.step(t, h, out.omega_left, out.omega_right)
                last, now, t = t, now + h, t + h
            stops.append((last, plant.measured_pose[:2]))
            reason = "stopped: pose stale" if phase == 0 else "stopped: tracked 4 s"
            for _ in range(4 if phase == 0 else 1):
                log.write(now, reason, Pose(*plant.measured_pose), 0.6, t, setpoint=Setpoint(0.0, 0.0))
                now += h
    return stops


def test_a_gateway_log_reads_back_as_its_tracking_rows_and_its_stops(tmp_path):
    scenario = load_scenario("paper-circle")
    path = tmp_path / "flight.csv"
    stops = _gateway_log(path, scenario)
    run = read_run_csv(path)
    assert run.kind == GATEWAY and run.result["time"].size == 100
    assert np.allclose(np.diff(run.result["time"]), 0.04)  # the held clock: no gap at the stop
    assert [(s.reason, s.time) for s in run.stops] == [
        ("stopped: pose stale", stops[0][0]),
        ("stopped: tracked 4 s", stops[1][0]),
    ]
    assert (run.stops[0].x, run.stops[0].y) == stops[0][1]
    applied_v, applied_omega = body_velocity(run.result["omega_left"], run.result["omega_right"],
                                             scenario.tracker_vehicle())  # fmt: skip
    assert np.allclose(run.sent.v, applied_v) and np.allclose(run.sent.omega, applied_omega)
    assert np.isnan(run.result["v"]).all()  # the vehicle's own velocity is not in a log
    fig = result_figure(run.result, scenario=scenario, stops=run.stops, sent=run.sent)
    path_ax, *timed = _axes(fig)
    assert _line(path_ax, "gateway stop").get_xdata().tolist() == [s.x for s in run.stops]
    for ax in timed:
        marks = [line.get_xdata()[0] for line in ax.get_lines() if line.get_linestyle() == "-."]
        assert marks == [s.time for s in run.stops], ax.get_title()
    assert "stopped: pose stale" in " ".join(text.get_text() for text in timed[0].texts)
    assert np.array_equal(_line(fig.axes[2], "sent (setpoint)").get_ydata(), run.sent.v)


def _agvfmu(args, cwd):
    return subprocess.run([*AGVFMU, *args], cwd=cwd, capture_output=True, text=True, timeout=120)


@pytest.mark.slow
def test_the_plot_command_redraws_what_simulate_drew_and_draws_a_gateway_log(tmp_path):
    toml = _limited_toml(tmp_path, stop_time=3.0)
    done = _agvfmu(["simulate", str(toml), "--in-process", "--out", "out"], tmp_path)
    assert done.returncode == 0, done.stderr
    drawn = imread(tmp_path / "out" / "circle-limited.png")
    done = _agvfmu(
        ["plot", "out/circle-limited.csv", "--scenario", str(toml), "--out", "again/c.png"], tmp_path
    )
    assert done.returncode == 0 and done.stdout.strip() == "wrote again/c.png", done.stdout + done.stderr
    assert np.array_equal(imread(tmp_path / "again" / "c.png"), drawn)  # the same figure, pixel for pixel

    _gateway_log(tmp_path / "logs" / "flight.csv", load_scenario("paper-circle"))
    done = _agvfmu(["plot", "logs/flight.csv"], tmp_path)  # no --scenario: vehicle fitted from the rows
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "wrote logs/flight.png"
    image = imread(tmp_path / "logs" / "flight.png")
    assert image.shape[:2] == (1375, 1320) and image[..., :3].std() > 0.05


def test_applied_velocity_without_a_scenario_uses_the_geometry_the_rows_imply(tmp_path):
    scenario = load_scenario(_limited_toml(tmp_path))
    run = simulate(scenario, 0.01, 3.0)
    fig = result_figure(run)  # no scenario: vehicle fitted, limit read from the saturated rows
    v_ax = _axes(fig)[2]
    expected, _ = body_velocity(run["omega_left"], run["omega_right"], scenario.tracker_vehicle())
    assert np.allclose(_line(v_ax, "applied (after the limit)").get_ydata(), expected, rtol=1e-9, atol=1e-12)
    assert "wheel limit ±15 rad/s (from the rows where it acted)" in fig.get_suptitle()
    assert "k1" not in fig.get_suptitle()


@pytest.mark.slow
@pytest.mark.parametrize(
    "name, content, says",
    [
        ("figure.png", None, r"figure\.png: not a CSV file \(not UTF-8 text\)"),
        (
            "other.csv",
            "a,b,c\n1,2,3\n",
            r"other\.csv: not a CSV agvfmu simulate or gateway --log wrote .*lacks time",
        ),
        (
            "idle.csv",
            "gateway-idle",
            r"idle\.csv: a gateway log with no tracking rows \(states: waiting: no vehicle\)",
        ),
        ("missing.csv", "", r"missing\.csv: no such file"),
    ],
)
def test_the_plot_command_refuses_a_file_it_did_not_write_in_one_line(tmp_path, name, content, says):
    import re

    path = tmp_path / name
    if name == "figure.png":
        plot_result(simulate(load_scenario("paper-circle"), 0.05, 0.5), path)
    elif content == "gateway-idle":
        with FlightLog(path) as log:
            log.write(1.0, "waiting: no vehicle", None, math.inf)
    elif content:
        path.write_text(content, encoding="utf-8")
    before = sorted(p.name for p in tmp_path.iterdir())
    done = _agvfmu(["plot", name], tmp_path)
    assert done.returncode == 1 and done.stdout == "", done.stdout
    lines = done.stderr.splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and "Traceback" not in done.stderr, done.stderr
    assert re.search(says, lines[0]), lines[0]
    assert sorted(p.name for p in tmp_path.iterdir()) == before  # nothing written


def _drawn(fig):
    fig.draw_without_rendering()
    return fig.canvas.get_renderer()


@pytest.mark.slow
def test_the_settling_times_labels_never_overlap():
    # warehouse-route settles y_e at 2.16 s and x_e at 2.33 s: side by side, the labels would overlap
    from agvfmu.tools.plotting import settling_label_rows

    scenario = load_scenario("warehouse-route")
    run = simulate(scenario)
    m = run.metrics()
    assert abs(m.settling_x - m.settling_y) < 0.5
    fig = result_figure(run, scenario=scenario)
    renderer = _drawn(fig)
    errors_ax = _axes(fig)[1]
    labels = settling_label_rows(errors_ax)
    assert len(labels) == 3
    boxes = [label.get_window_extent(renderer) for label in labels]
    for i, a in enumerate(boxes):
        assert errors_ax.get_window_extent().contains(a.x0, a.y0) and errors_ax.get_window_extent().contains(
            a.x1, a.y1
        )
        for b in boxes[i + 1 :]:
            assert not a.overlaps(b), (a, b)
    for label, when in zip(sorted(labels, key=lambda t: t.get_position()[0]),
                           sorted((m.settling_x, m.settling_y, m.settling_theta)), strict=True):  # fmt: skip
        assert label.get_position()[0] == when and f"{when:.2f} s" in label.get_text()


def test_commanded_and_applied_both_show_where_the_limit_does_not_act():
    scenario = load_scenario("paper-circle")  # no limit: applied = commanded exactly
    run = simulate(scenario)
    fig = result_figure(run, scenario=scenario)
    _, _, v_ax, omega_ax, _, _ = _axes(fig)
    for ax, which in ((v_ax, "v"), (omega_ax, "omega")):
        commanded, applied = _line(ax, "commanded (law)"), _line(ax, "applied (no limit)")
        actual = _line(ax, "plant's actual")
        assert np.array_equal(commanded.get_ydata(), run[f"{which}_cmd"])
        assert np.allclose(commanded.get_ydata(), applied.get_ydata())  # the case where one hid the other
        assert commanded.get_linewidth() >= applied.get_linewidth() + 2.0  # it shows on both sides
        assert (commanded.get_alpha() or 1.0) < 1.0 and applied.get_zorder() > commanded.get_zorder()
        assert actual.get_zorder() > applied.get_zorder() and actual.get_linestyle() == ":"
        legend = [text.get_text() for text in ax.get_legend().get_texts()]
        assert {"commanded (law)", "applied (no limit)", "plant's actual"} <= set(legend)


def test_a_legend_lists_only_what_can_be_seen():
    from agvfmu.tools.plotting import new_figure, visible_legend

    fig = new_figure(4, 3)
    ax = fig.subplots()
    t = np.linspace(0.0, 1.0, 50)
    ax.plot(t, t, label="seen")
    ax.plot(t, t + 100.0, label="out of view")
    ax.plot(t, np.sin(t), linewidth=1.0, label="covered")
    ax.plot(t, np.sin(t), linewidth=2.0, label="cover")
    ax.plot(t, np.cos(t), linewidth=4.0, alpha=0.3, label="wide band")
    ax.plot(t, np.cos(t), linewidth=1.0, label="over the band")
    ax.plot([], [], label="legend only")
    ax.set_ylim(-0.5, 1.5)
    _drawn(fig)
    assert visible_legend(ax)[1] == ["seen", "cover", "wide band", "over the band", "legend only"]


@pytest.mark.parametrize("kind", ["simulate", "gateway-log"])
def test_every_legend_entry_of_a_run_figure_is_drawn_inside_its_panel(tmp_path, kind):
    scenario = load_scenario(_limited_toml(tmp_path))
    if kind == "simulate":
        fig = result_figure(simulate(scenario), scenario=scenario)
    else:
        _gateway_log(tmp_path / "flight.csv", scenario)
        run = read_run_csv(tmp_path / "flight.csv")
        fig = result_figure(run.result, scenario=scenario, stops=run.stops, sent=run.sent)
    _drawn(fig)
    for ax in _axes(fig):
        (x0, x1), (y0, y1) = sorted(ax.get_xlim()), sorted(ax.get_ylim())
        for text in ax.get_legend().get_texts():
            lines = [line for line in ax.get_lines() if line.get_label() == text.get_text()]
            for line in lines:
                x, y = (np.asarray(a, dtype=float) for a in line.get_data())
                if line.get_transform() == ax.transData and x.size:
                    assert np.any((x >= x0) & (x <= x1) & (y >= y0) & (y <= y1)), (
                        ax.get_title(),
                        text.get_text(),
                    )
                elif x.size:
                    assert np.any((y >= y0) & (y <= y1)), (ax.get_title(), text.get_text())


def test_the_papers_limited_circle_shows_the_limit_acting():
    scenario = load_scenario("paper-circle")
    limited = scenario.replace(tracker={"wheel_speed_max": 20.0}, plant={"wheel_speed_max": 20.0})
    run = simulate(limited)
    fig = result_figure(run, scenario=limited)
    _drawn(fig)
    _, _, v_ax, omega_ax, wheels_ax, _ = _axes(fig)
    assert run.saturated.any()
    for ax in (v_ax, omega_ax, wheels_ax):
        legend = [text.get_text() for text in ax.get_legend().get_texts()]
        assert "limit acting" in legend and any(label.startswith("limit ") and "=" in label or "±" in label
                                                 for label in legend), legend  # fmt: skip
    limit = _line(wheels_ax, "limit ±20 rad/s")
    y0, y1 = wheels_ax.get_ylim()
    assert y0 < -20.0 and 20.0 < y1 and limit.get_ydata()[0] == 20.0
    assert "wheel limit ±20 rad/s" in fig.get_suptitle()
    applied = _line(v_ax, "applied (after the limit)").get_ydata()
    assert np.max(np.abs(applied)) <= 2.0 + 1e-9 < np.max(np.abs(run["v_cmd"]))  # asked for more


@pytest.fixture(scope="module")
def small_tunings():
    from agvfmu.tools.tuning import TuningOptions, tune, tuning_legs

    circle = load_scenario("paper-circle")
    legs = tuning_legs(circle, [load_scenario("warehouse-route")])[1:]
    options = TuningOptions(budget=32, family_size=2, stop_time=6.0)
    return tune(circle, options), tune(circle, dataclasses.replace(options, budget=64), legs=legs)


def test_the_tuning_figure_shows_its_search_at_one_generation_and_every_leg(small_tunings):
    from agvfmu.tools.tuning.output import search_points, tuning_figure

    one, two_legs = small_tunings
    for result, legs in ((one, 1), (two_legs, 2)):
        fig = tuning_figure(result)
        _drawn(fig)
        paths = [ax for ax in fig.axes if ax.get_title().startswith("path: ")]
        assert [ax.get_title() for ax in paths] == [
            f"path: {s.name} (nominal start)" for s in (result.scenario, *result.legs)
        ]
        assert len(paths) == legs
        (search,) = [ax for ax in fig.axes if ax.get_title() == "search"]
        generation, cost = search_points(result)
        y0, y1 = search.get_ylim()
        assert generation.size >= 1 and np.all((cost > y0) & (cost < y1))
        assert y0 < result.baseline.cost < y1
        ticks = [t for t in search.get_xticks() if search.get_xlim()[0] <= t <= search.get_xlim()[1]]
        assert ticks and all(float(t).is_integer() for t in ticks)
        (errors,) = [ax for ax in fig.axes if ax.get_title() == "position error"]
        names = [line.get_label() for line in errors.get_lines()]
        assert len(names) == 2 * legs  # both gain sets of every leg (--also drew the first leg only)
        if legs > 1:
            for leg in (result.scenario, *result.legs):
                assert sum(name.startswith(f"{leg.name}, ") for name in names) == 2, names
    assert list(search_points(one)[0]) == [1.0] and search_points(one)[1][0] == one.tuned.cost
