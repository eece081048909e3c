"""All-Garment and Category priors from per-garment, per-arm records (core.priors)."""

import json

import numpy as np
import pytest

from core.bandit import ArmPrior, ThompsonBandit
from core.params import ParamSpace
from core.priors import ArmStats, build_prior


def rec(garment, category, arm, mean, std=0.05, n=5):
    return ArmStats(garment, category, arm, mean, std, n)


RECORDS = [
    # arm 0: three towels and two jeans
    rec("towel-1", "towel", 0, 0.90), rec("towel-2", "towel", 0, 0.80), rec("towel-3", "towel", 0, 0.85),
    rec("jeans-1", "jeans", 0, 0.60), rec("jeans-2", "jeans", 0, 0.70),
    # arm 1: one towel only; arm 2: two jeans; arm 3: nobody
    rec("towel-1", "towel", 1, 0.40, std=0.07),
    rec("jeans-1", "jeans", 2, 0.50), rec("jeans-2", "jeans", 2, 0.5001),
]


def test_all_garment_prior_is_the_mean_and_spread_across_garments():
    prior = build_prior(RECORDS, 4, "all")
    arm0 = [0.90, 0.80, 0.85, 0.60, 0.70]
    assert prior.kind == "all"
    assert prior.mean[0] == pytest.approx(np.mean(arm0))
    assert prior.std[0] == pytest.approx(np.std(arm0, ddof=1))  # 0.1204...
    assert prior.mean[1] == pytest.approx(0.40) and prior.std[1] == 1.0  # one garment: no spread known
    assert prior.mean[2] == pytest.approx(0.50005) and prior.std[2] == 0.02  # floored
    assert (prior.mean[3], prior.std[3]) == (0.5, 1.0)  # no data: the paper's uninformed prior


def test_category_prior_uses_only_that_category():
    towel = build_prior(RECORDS, 4, "category", "towel")
    assert towel.kind == "category"
    assert towel.mean[0] == pytest.approx(0.85)
    assert towel.std[0] == pytest.approx(0.05)  # std of 0.90, 0.80, 0.85 (ddof 1)
    assert (towel.mean[2], towel.std[2]) == (0.5, 1.0)  # only jeans tried arm 2
    jeans = build_prior(RECORDS, 4, "category", "jeans")
    assert jeans.mean[0] == pytest.approx(0.65) and jeans.std[0] == pytest.approx(np.std([0.6, 0.7], ddof=1))
    # kind "all" ignores the category the runner may pass along
    assert build_prior(RECORDS, 4, "all", "towel") == build_prior(RECORDS, 4, "all")


def test_duplicate_records_of_a_garment_count_once_weighted_by_trials():
    recs = [rec("dress-1", "dress", 0, 0.70, n=2), rec("dress-1", "dress", 0, 0.80, n=6),
            rec("dress-2", "dress", 0, 0.60, n=3)]
    prior = build_prior(recs, 1, "category", "dress")
    g1 = (2 * 0.70 + 6 * 0.80) / 8
    assert prior.mean[0] == pytest.approx((g1 + 0.60) / 2)
    assert prior.std[0] == pytest.approx(np.std([g1, 0.60], ddof=1))


def test_min_std_floor_is_configurable_and_the_prior_drives_a_bandit():
    prior = build_prior(RECORDS, 16, "all", min_std=0.05)
    assert prior.std[2] == 0.05
    bandit = ThompsonBandit(ParamSpace.paper(), prior)
    mean, scale = bandit.posterior()  # before any trial: exactly the prior
    assert mean == pytest.approx(prior.mean) and scale == pytest.approx(prior.std)
    assert ArmPrior.from_dict(json.loads(json.dumps(prior.to_dict()))) == prior


def test_records_round_trip_through_plain_data():
    r = RECORDS[0]
    assert ArmStats.from_dict(json.loads(json.dumps(r.to_dict()))) == r
    with pytest.raises(ValueError, match="lacks field 'std'"):
        ArmStats.from_dict({"garment": "g", "category": "c", "arm": 0, "mean": 0.5, "n": 1})


@pytest.mark.parametrize("kwargs, message", [
    ({"kind": "category", "category": "hat"}, "no training records for category 'hat'.*jeans, towel"),
    ({"kind": "category"}, "no training records for category None"),
    ({"kind": "garment"}, "prior kind: .garment. is not one of all, category"),
    ({"std_mode": "median"}, "prior std mode: .median. is not one of between, pooled"),
    ({"n_arms": 2}, "garment 'jeans-1' names arm 2, but the grid has 2 arms"),
    ({"n_arms": 0}, "n_arms must be"),
    ({"min_std": 0.0}, "min_std must be finite and > 0"),
])
def test_bad_requests_are_named(kwargs, message):
    args = {"n_arms": 4, "kind": "all", **kwargs}
    with pytest.raises(ValueError, match=message):
        build_prior(RECORDS, args.pop("n_arms"), **args)


@pytest.mark.parametrize("fields, message", [
    ({"mean": float("nan")}, "mean coverage must be a finite number"),
    ({"std": float("inf")}, "std must be a finite number >= 0"),
    ({"std": -0.1}, "std must be a finite number >= 0"),
    ({"n": 0}, "n must be a whole number >= 1, got 0; leave arms without trials out"),
    ({"arm": -1}, "arm must be a whole number >= 0"),
    ({"garment": ""}, "garment must be a non-empty string"),
])
def test_bad_records_are_named(fields, message):
    base = {"garment": "towel-1", "category": "towel", "arm": 0, "mean": 0.8, "std": 0.05, "n": 4}
    with pytest.raises(ValueError, match=message):
        ArmStats(**{**base, **fields})


def test_a_garment_in_two_categories_is_refused():
    with pytest.raises(ValueError, match="garment 'x' has records in two categories"):
        build_prior([rec("x", "towel", 0, 0.5), rec("x", "dress", 1, 0.5)], 2, "all")


def test_numpy_numbers_are_accepted_as_record_fields():
    r = ArmStats("towel-1", "towel", np.int64(3), np.float32(0.8), np.float64(0.05), np.int32(4))
    assert build_prior([r], 4, "all").mean[3] == pytest.approx(0.8)
