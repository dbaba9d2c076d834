"""The sanity table: its failure rate against a closed form, its gradient check, the CLI."""

import json

import numpy as np
import pytest
from scipy.stats import ncx2

from mjx_robust import cli
from mjx_robust.errors import ConfigError
from mjx_robust.paper import sanity


def test_failure_rate_matches_the_closed_form_and_the_gradient_check_passes():
    """toy-gaussian: y ~ N(0, I_2), J = 0.25 |y - x0|^2, failure J >= 2, so P(fail) = P(|y - x0|^2 >= 8),
    a noncentral chi-square tail with 2 degrees of freedom and non-centrality |x0|^2."""
    row = sanity.sanity("toy-gaussian", n=20_000, grad_points=3, batch=5_000)
    x0 = np.asarray(sanity.initial_design(__import__("mjx_robust").scenarios.load("toy-gaussian"), 0))
    p = float(ncx2.sf(8.0, 2, float(x0 @ x0)))
    se = np.sqrt(p * (1 - p) / row["samples"])
    assert abs(row["failure_rate"] - p) < 4 * se, (row["failure_rate"], p)
    lo, hi = row["failure_rate_ci95"]
    assert lo < row["failure_rate"] < hi and hi - lo < 8 * se
    assert row["failures"] == round(row["failure_rate"] * row["samples"])
    assert row["in_band"] == (sanity.BAND[0] <= row["failure_rate"] <= sanity.BAND[1])
    assert row["cost"]["nonfinite"] == 0 and row["cost"]["min"] >= 0.0
    # a quadratic: central differences are exact up to rounding in float64
    assert len(row["gradient"]) == 3 and row["fd_rel_err_max"] < 1e-8
    for check in row["gradient"]:
        # dJ/dy = -dJ/dx = 2a (y - x), so |grad|^2 = 8 a^2 |y - x|^2 = 8 a J = 2 J (a = 0.25)
        assert check["grad_norm"] == pytest.approx(np.sqrt(2 * check["cost"]), rel=1e-6)
        assert check["grad_finite"]


def test_initial_design_is_the_runs_and_bad_sizes_raise():
    from mjx_robust import scenarios

    sc = scenarios.load("toy-gaussian")
    a, b = sanity.initial_design(sc, 0), sanity.initial_design(sc, 1)
    assert a.shape == (2,) and not np.allclose(a, b)
    with pytest.raises(ConfigError, match="n must be"):
        sanity.sanity("toy-gaussian", n=0)


def test_cli_sanity_writes_json_and_rejects_unknown_scenarios(tmp_path, capsys):
    out = tmp_path / "s.json"
    assert cli.main(["sanity", "toy-gaussian", "--samples", "500", "--grad-points", "1", "--json", str(out)]) == 0
    data = json.loads(out.read_text())
    assert data["band"] == list(sanity.BAND) and data["rows"][0]["samples"] == 500
    assert "| toy-gaussian | 500 |" in capsys.readouterr().out
    assert cli.main(["sanity", "no-such-scenario", "--samples", "10"]) == 2
    assert cli.main(["sanity", "toy-gaussian", "--samples", "0"]) == 2
