"""Tuning over a family of vehicle responses (responses x poses), with and without prediction."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from agvfmu.sim.scenarios import load_scenario
from agvfmu.tools.tuning.search import TuningOptions, evaluate_gains, family_cost, gain_report

FAMILY = load_scenario("models/tuning/field-family.toml")
SMALL = dataclasses.replace(FAMILY, family=FAMILY.family[:3], stop_time=8.0)
OPTIONS = TuningOptions(family_size=2)
GAINS = [1.0, 1.0, 4.0, 2.0]


@pytest.mark.slow
def test_a_candidate_is_costed_over_every_member_and_start() -> None:
    # kills: the family reduced to its first member, or to the scenario's start
    report = gain_report(SMALL, GAINS, OPTIONS)
    assert len(report.run_costs) == 3 * 2 and len(report.members) == 3
    assert evaluate_gains(SMALL, np.array([GAINS]), OPTIONS)[0] == report.cost
    fewer = dataclasses.replace(SMALL, family=SMALL.family[:1])
    assert gain_report(fewer, GAINS, OPTIONS).cost != report.cost
    assert report.members[1].name == "skid-steer-s8" and report.members[1].max_error > 0.0


def test_a_diverged_member_dominates_the_family_cost() -> None:
    # kills: the family cost as the plain mean
    costs = np.array([1.0, 2.0, 1e3])
    assert family_cost(costs, np.array([False, False, True]), OPTIONS, SMALL) >= 1e3 + np.mean(costs)
    assert family_cost(costs[:2], np.array([False, False]), OPTIONS, SMALL) == 1.5


@pytest.mark.slow
def test_prediction_is_part_of_the_tuned_loop() -> None:
    # kills: TuningOptions.predict not reaching the batch
    plain = gain_report(SMALL, GAINS, OPTIONS).cost
    predicted = gain_report(SMALL, GAINS, dataclasses.replace(OPTIONS, predict=True)).cost
    assert plain != predicted
