"""Binning of μ over runs (pure numpy): means, standard errors, excluded non-tangent states."""

import numpy as np
import pytest

from hydrogel_dolfinx.analysis.statistics import bin_by_pressure, tangent_states


def run(n_omega, pressure, mu_step, mu_linear):
    cols = {"pressure": np.asarray(pressure, float), "mu_step": np.asarray(mu_step, float),
            "mu_linear": np.asarray(mu_linear, float)}
    return {"config": {"n_omega": n_omega}, "columns": cols}


def test_tangent_states_need_both_routes_to_agree():
    c = run(0.05, [1, 2, 3, 4], [0.5, 0.5, np.nan, -0.2], [0.51, 0.6, 0.5, 0.5])["columns"]
    # 2 % apart: kept; 20 %: a rearrangement set off by the step; NaN: no step result
    assert tangent_states(c, agree=0.05).tolist() == [True, False, False, False]


def test_bins_mean_stderr_and_counts():
    runs = [run(0.05, [0.5, 1.5, 1.7], [0.2, 0.6, 0.7], [0.2, 0.6, 0.7]),
            run(0.05, [1.2, 1.9], [0.5, 9.0], [0.5, 0.4])]
    b = bin_by_pressure(runs, np.array([0.0, 1.0, 2.0]))
    assert [x["count"] for x in b] == [1, 3]
    assert b[1]["mean"] == pytest.approx(0.6)
    assert b[1]["stderr"] == pytest.approx(np.std([0.6, 0.7, 0.5], ddof=1) / np.sqrt(3))
    assert b[1]["excluded"] == 1 and b[0]["excluded"] == 0
    assert b[0]["stderr"] != b[0]["stderr"]  # one value: no standard error (NaN)


def test_binned_table_round_trips_as_plain_numbers(tmp_path):
    import csv

    from hydrogel_dolfinx.analysis.statistics import write_binned

    b = bin_by_pressure([run(0.05, [0.5, 0.7], [0.2, 0.3], [0.2, 0.3])], np.array([0.0, 1.0]))
    with open(write_binned(tmp_path / "e.csv", b)) as f:
        row = next(csv.DictReader(f))
    assert float(row["pressure_lo"]) == 0.0 and float(row["mean"]) == pytest.approx(0.25)
