"""Gain tuning, the report: the tuned gains against the scenario's, measure by measure, in words.

The family cost the search minimises adds to the tracking cost a penalty for reaching the
tracker's wheel-speed limit, and the scenario's gains seed the search, so "the tuned gains
cost less" is true by construction and, where the scenario's gains reach the limit, says
mostly that the penalty went away. The report therefore compares the two gain sets on each
measure apart (family cost, tracking cost, penalty, settling, peak wheel speed, saturation,
divergence) and says which improved and which got worse.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from .search import LOG10_BOUNDS, GainReport, TuningOptions, TuningResult

__all__ = ["Change", "changes", "headline", "verdict", "summary", "report_markdown"]


def _format(value: float, unit: str) -> str:
    if math.isnan(value):
        return "n/a"
    if unit == "s":
        return "never" if math.isinf(value) else f"{value:.2f} s"
    if unit == "runs":
        return f"{value:.0f}"
    if unit == "rad/s":
        return f"{value:.2f} rad/s"
    return "inf" if math.isinf(value) else f"{value:.4f}"


@dataclass(frozen=True)
class Change:
    """One measure, the scenario's gains against the tuned gains; lower is better for every one.

    Attributes
    ----------
    measure : str
        What is measured, in words.
    unit : str
        ``"s"`` (shown as seconds, inf as "never"), ``"rad/s"``, ``"runs"`` or ``""`` (a cost).
    baseline, tuned : float
        The scenario's gains' value and the tuned gains' value.
    """

    measure: str
    unit: str
    baseline: float
    tuned: float

    @property
    def verdict(self) -> str:
        """``"improved"``, ``"worse"``, ``"unchanged"`` or ``"not comparable"`` (a nan)."""
        if math.isnan(self.baseline) or math.isnan(self.tuned):
            return "not comparable"
        if self.tuned < self.baseline:
            return "improved"
        return "worse" if self.tuned > self.baseline else "unchanged"

    def describe(self) -> str:
        """``"tracking cost 2.4006 -> 3.2324 (34.7 % higher)"``: the scenario's value first."""
        text = f"{self.measure} {_format(self.baseline, self.unit)} -> {_format(self.tuned, self.unit)}"
        finite = math.isfinite(self.baseline) and math.isfinite(self.tuned)
        if finite and self.baseline != 0.0 and self.tuned != self.baseline and self.unit != "runs":
            relative = self.tuned / self.baseline - 1.0
            text += f" ({100.0 * abs(relative):.1f} % {'higher' if relative > 0.0 else 'lower'})"
        return text


def changes(result: TuningResult) -> tuple[Change, ...]:
    """Every measure the report compares, in the order it lists them."""
    b, t = result.baseline, result.tuned

    def change(measure: str, unit: str, field: str) -> Change:
        return Change(measure, unit, float(getattr(b, field)), float(getattr(t, field)))

    return (
        change("family cost (tracking + penalty, what the search minimises)", "", "cost"),
        change("tracking cost (IAE + effort term, no penalty)", "", "tracking_cost"),
        change("penalty for reaching the wheel-speed limit or diverging", "", "penalty"),
        change("settling of the nominal run", "s", "settling"),
        change("worst settling over the family", "s", "worst_settling"),
        change("peak wheel speed", "rad/s", "peak_wheel"),
        change("longest saturation", "s", "saturation_time"),
        change("diverged runs", "runs", "diverged"),
        change("diverged runs with the scenario's own tracker limit", "runs", "diverged_without_limit"),
    )


def headline(result: TuningResult) -> str:
    """One sentence on the tracking cost alone, the criterion the seed does not win by construction."""
    b, t = result.baseline, result.tuned
    tracking = changes(result)[1]
    if tracking.verdict == "improved":
        return f"The tuned gains track better: {tracking.describe()}."
    if tracking.verdict == "unchanged":
        return f"The tuned gains track as the scenario's do: {tracking.describe()}."
    where = (
        f" What fell is the penalty ({b.penalty:.4f} -> {t.penalty:.4f}): the scenario's gains reach "
        f"the {result.wheel_limit:g} rad/s limit and the tuned gains do not."
        if b.saturation_time > 0.0 and t.saturation_time == 0.0 and math.isfinite(b.penalty)
        else ""
    )
    return f"The tuned gains track worse: {tracking.describe()}.{where}"


def verdict(result: TuningResult) -> str:
    """What improved, what got worse and what stayed the same, as plain sentences."""
    groups: dict[str, list[str]] = {}
    for change in changes(result):
        groups.setdefault(change.verdict, []).append(change.describe())
    lines = [
        f"{label}: {'; '.join(groups[key])}."
        for key, label in (
            ("improved", "Improved"),
            ("worse", "Worse"),
            ("unchanged", "Unchanged"),
            ("not comparable", "Not comparable"),
        )
        if key in groups
    ]
    return "\n".join(lines)


def _gains(report: GainReport) -> str:
    return ", ".join(f"{g:.4g}" for g in report.gains)


def summary(result: TuningResult) -> str:
    """The report in a few lines, for a terminal."""
    return f"tuned k1..k4 = {_gains(result.tuned)} (scenario's: {_gains(result.baseline)})\n" + "\n".join(
        (headline(result), verdict(result))
    )


_HEADER = (
    "| gains | k1, k2, k3, k4 | family cost | tracking cost | penalty | mean IAE | mean effort "
    "| settling x_e / y_e / theta_e (nominal run) | worst settling (family) | peak wheel (rad/s) "
    "| saturated (worst run) | diverged |\n|---|---|---|---|---|---|---|---|---|---|---|---|"
)


def _row(label: str, g: GainReport) -> str:
    seconds = [_format(v, "s") for v in (g.settling_x, g.settling_y, g.settling_theta)]
    worst = _format(g.worst_settling, "s")
    return (
        f"| {label} | {_gains(g)} | {g.cost:.4f} | {_format(g.tracking_cost, '')} | {_format(g.penalty, '')} "
        f"| {g.iae:.4f} | {g.effort:.2f} | {' / '.join(seconds)} | {worst} | {g.peak_wheel:.2f} "
        f"| {g.saturation_time:.2f} s | {g.diverged} of {len(g.run_costs)} |"
    )


def _member_rows(report: GainReport) -> dict[str, str]:
    return {
        m.name: f"{_format(m.max_error * 100, '')} / {_format(m.rms_error * 100, '')} cm, "
        f"{_format(m.max_heading_error, '')} rad, {m.peak_wheel:.1f} rad/s, {m.peak_omega:.2f} rad/s"
        + (" (diverged)" if m.diverged else "")
        for m in report.members
    }


def _members(result: TuningResult) -> str:
    """The per-member table: errors after convergence from the scenario's start, both gain sets."""
    if not result.tuned.members:
        return ""
    base, tuned = _member_rows(result.baseline), _member_rows(result.tuned)
    after = result.options.converged_after
    legs = " (a member *on LEG*: on that scenario, from its start)" if result.legs else ""
    lines = [
        f"Per vehicle response, from the scenario's start{legs}, after t = {after:g} s: max / rms "
        "position error, max |theta_e|, peak wheel speed, peak |omega_cmd|.",
        "",
        "| member | scenario's gains | tuned gains |",
        "|---|---|---|",
    ]
    lines += [f"| {name} | {base.get(name, '')} | {row} |" for name, row in tuned.items()]
    return "\n".join(lines) + "\n"


def _family_text(result: TuningResult) -> str:
    scenario = result.scenario
    if not scenario.family:
        own = scenario.response
        return "" if own is None else f"- Vehicle response (in place of the plant's wheel options): {own}."
    lines = [f"- Vehicle-response family ({len(scenario.family)} members, each from every start; "
             "a diverged run adds the divergence cost to the family cost):"]  # fmt: skip
    lines += [f"  - {m.name}: {m.response}" for m in scenario.family]
    return "\n".join(lines)


def _late_term(o: TuningOptions) -> str:
    if o.convergence_weight <= 0.0:
        return ""
    return f" + {o.convergence_weight:g} * IAE(position error after {o.converged_after:g} s)"


def _legs_text(result: TuningResult) -> str:
    if not result.legs:
        return ""
    o = result.options
    lines = ["- Further scenarios in the family (each with the same vehicle responses, limits and "
             "prediction, from its own start and as many perturbed copies):"]  # fmt: skip
    for leg in result.legs:
        r, p = leg.reference, leg.plant
        lines.append(
            f"  - {leg.name} ({leg.title}): route `{r.get('route', '')!r}`, v_ref0 = {r['v_ref0']} m/s, "
            f"omega_ref0 = {r['omega_ref0']} rad/s; start x0, y0, theta0 = {p['x0']:g} m, {p['y0']:g} m, "
            f"{p['theta0']:.4g} rad; runs of {o.stop_for(leg)} s at h = {o.step_for(leg)} s."
        )
    return "\n".join(lines) + "\n"


def report_markdown(result: TuningResult, files: dict[str, str]) -> str:
    """The tuning report (Markdown): the comparison, the figure, what was tuned for, cost, search.

    ``files`` names the ``"plot"`` (relative to the report; absent: no figure) and the tuned ``"toml"``.
    """
    o = result.options
    tuned, base = result.tuned, result.baseline
    name = result.scenario.name
    limit = (
        "The tuned gains stay within the wheel-speed limit and the vehicle's speed and yaw-rate "
        f"caps on every run of the family (peak {tuned.peak_wheel:.2f} rad/s, never saturated)."
        if tuned.within_limit
        else f"The tuned gains reach the wheel-speed limit for up to {tuned.saturation_time:.2f} s; "
        f"their commands stay at a limit (the wheel speeds or the vehicle's caps) for up to "
        f"{tuned.pinned_time:.2f} s at a time, and the gateway's pinned-commands rule "
        f"(--pinned-time {o.pinned_time:g} s) stops {tuned.pinned} run(s) of the family."
    )
    r = result.scenario.reference
    p = result.scenario.plant
    own_limit = result.scenario.tracker["wheel_speed_max"]
    figure = (
        f"![{name} tuning]({files['plot']})"
        if "plot" in files
        else "(No figure: matplotlib, agvfmu's [plot] extra, is not installed.)"
    )
    return f"""# Gain tuning: {name}

{headline(result)}
{limit}

{verdict(result)}

{_HEADER}
{_row("scenario's (paper's)", base)}
{_row("tuned", tuned)}

The tracking cost is the family mean of IAE + {o.effort_weight:g} * effort{_late_term(o)}, without the limit
terms; the penalty is what those terms add to it in the family cost (n/a where a run diverged).
"Diverged runs with the scenario's own tracker limit" count the family's runs that diverge
with `wheel_speed_max = {own_limit}` (0 = none) in place of {result.wheel_limit} rad/s.

{figure}

Tuned scenario: `{files["toml"]}` (run it with `agvfmu simulate {files["toml"]}`; its `[tracker]`
table is what the FMUs and the gateway take).

{_members(result)}
## What was tuned for

- Reference: `route = {r.get("route", "")!r}`, v_ref0 = {r["v_ref0"]} m/s,
  omega_ref0 = {r["omega_ref0"]} rad/s.
- Plant: dead time {p["dead_time"]} s, wheel lag {p["wheel_lag"]} s, wheel acceleration limit
  {p["wheel_accel_max"]} rad/s^2 (0 = none), motor limit {p["wheel_speed_max"]} rad/s (0 = none).
- Family: the scenario's initial pose and {o.family_size - 1} more, perturbed uniformly by up to
  {o.position_spread} m in x and y and {o.heading_spread} rad in theta (seed {o.seed}).
- Tracker wheel-speed limit: {result.wheel_limit} rad/s in every run.
- Tracker delay prediction: {"on" if o.predict_for(result.scenario) else "off"}.
{_family_text(result)}
- Runs of {o.stop_for(result.scenario)} s at h = {o.step_for(result.scenario)} s.
{_legs_text(result)}
## Cost

Per run, `J = IAE(x_e) + IAE(y_e) + IAE(theta_e) + {o.effort_weight:g} * effort{_late_term(o)}
+ {o.saturation_weight:g} * saturation_time (+ {o.saturation_cost:g} if saturation_time > 0)`:
integrals of the absolute errors (m s and rad s, one radian counted as one metre), the
integral of the squared deviation of the applied wheel speeds from the reference's own wheel
speeds ((rad/s)^2 s; the feed-forward is free), and the time during which the tracker's
wheel-speed limit had to scale the command (s). The limit itself is never exceeded (the
tracker scales both wheels); reaching it at all costs a fixed {o.saturation_cost:g} more, so in
effect the limit is a constraint. A diverged run costs {o.diverged_cost:g} (and no run more).
A gain set's cost is the mean over the family. The scenario's gains seed the search, so the
tuned gains' family cost is at most theirs by construction; the tracking cost is the fairer
comparison.

## Search

scipy's differential evolution over log10(k1..k4) in {LOG10_BOUNDS}, seed {o.seed},
{o.population} candidates per generation, {len(result.history)} generations,
{result.evaluations} candidate evaluations ({result.evaluations * len(tuned.run_costs)} closed-loop runs),
the scenario's gains in the first population, batches of {o.batch_size} runs for the batch
simulator. Best family cost by generation: {", ".join(f"{c:.4f}" for c in result.history)}.
"""
