"""kin_common.validate: the shared checks for point arrays and YAML files."""

import numpy as np
import pytest

from kin_bringup.experiment import load_experiment
from kin_common.errors import ConfigError
from kin_common.validate import finite_rows, load_yaml
from kin_sim.arm import load_arm


def test_finite_rows_shapes():
    assert finite_rows([[1, 2], [3, 4]], 2, "X").dtype == float
    assert finite_rows([1, 2], 2, "x", single=True).shape == (1, 2)
    with pytest.raises(ValueError, match=r"^X: got shape \(2,\); allowed: \(n, 3\) as in fit$"):
        finite_rows([1, 2], 3, "X", hint=" as in fit")
    with pytest.raises(ValueError, match=r"^x: got shape \(1, 2\); allowed: \(2,\)$"):
        finite_rows([[1, 2]], 2, "x", single=True)


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_finite_rows_rejects_non_finite(bad):
    with pytest.raises(ValueError, match=r"^Q: got non-finite values \(NaN or inf\); allowed: finite"):
        finite_rows([[0.0, bad]], 2, "Q")


def test_load_yaml_names_the_key_and_where_the_parser_stopped(tmp_path):
    good = tmp_path / "good.yaml"
    good.write_text("a: [1, 2]\n")
    assert load_yaml(good, "config", "x") == ({"a": [1, 2]}, good)
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: x\nlinks: [1\n")
    with pytest.raises(ConfigError, match=r"^arm: got '.*bad.yaml'; allowed: valid YAML \(.*line 3") as e:
        load_arm(bad)
    assert "\n" not in str(e.value)  # one line for the CLI
    with pytest.raises(ConfigError, match=r"^config: got '.*bad.yaml'; allowed: valid YAML"):
        load_experiment(bad)
    with pytest.raises(ConfigError, match=r"^config: got '.*missing.yaml'; allowed: a path to an existing experiment"):
        load_experiment(tmp_path / "missing.yaml")
