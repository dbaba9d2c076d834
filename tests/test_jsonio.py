"""The one JSON converter: numpy / JAX values and non-finite floats, the same way in every file."""

import json
import math

import jax.numpy as jnp
import numpy as np

from mjx_robust import jsonio
from mjx_robust import runfolder as io
from mjx_robust.estimate import Estimate


def test_non_finite_values_become_null_and_finite_ones_round_trip_exactly():
    value = {
        "inf": math.inf,
        "minus_inf": -np.inf,
        "nan": np.float32("nan"),
        "array": np.array([1.5, np.inf, -np.inf, np.nan]),
        "jax": jnp.asarray([0.1, jnp.inf]),
        "tuple": (np.int64(3), np.bool_(True), 0.1),
        7: [np.float64(1e-300), -0.0],
    }
    out = jsonio.to_json(value)
    text = json.dumps(out, allow_nan=False)  # strict JSON: no Infinity / NaN tokens anywhere
    back = json.loads(text)
    assert back == out
    assert back["inf"] is None and back["minus_inf"] is None and back["nan"] is None
    assert back["array"] == [1.5, None, None, None]
    assert back["jax"][0] == float(np.float32(0.1)) and back["jax"][1] is None
    assert back["tuple"] == [3, True, 0.1] and type(back["tuple"][0]) is int and type(back["tuple"][1]) is bool
    assert back["7"] == [1e-300, -0.0] and math.copysign(1.0, back["7"][1]) == -1.0
    assert jsonio.to_json(back) == back  # converting again changes nothing


def test_the_run_folder_and_the_estimate_write_infinity_the_same_way(tmp_path):
    assert io.jsonable is jsonio.to_json
    est = Estimate(
        method="smc",
        p=0.0,
        interval=(0.0, math.inf),
        interval_kind="lognormal-lee-whiteley",
        simulator_calls=10,
        gradient_calls=0,
        ess=math.inf,
        wall_time=0.0,
        compile_time=0.0,
        converged=False,
        budget=10,
        diagnostics={"relative_std_error": math.nan, "final_level": -math.inf},
    )
    io.write_json(tmp_path / "estimate.json", est.to_dict())
    back = io.read_json(tmp_path / "estimate.json")
    assert back["ess"] is None and back["interval"] == [0.0, None]
    assert back["diagnostics"] == {"relative_std_error": None, "final_level": None}
    assert "Infinity" not in (tmp_path / "estimate.json").read_text()
