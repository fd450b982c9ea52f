"""Bad configs and bad command lines through the `kin` command itself: every one gives exactly
one error line naming what is wrong, exit code 2, and no traceback."""

import pytest
import yaml
from test_experiment_config import BAD

from kin_bringup.cli import main

CONFIGS = [(what, data) for what, data, _ in BAD]

COMMAND_LINES = [
    (["run"], "config"),
    (["run", "configs/experiments/nope.yaml"], "nope.yaml"),
    (["run", "configs/experiments/two_link.yaml", "--runs", "0"], "runs"),
    (["run", "configs/experiments/two_link.yaml", "--runs", "many"], "invalid int"),
    (["run", "configs/experiments/two_link.yaml", "--seed", "-3"], "seed"),
    (["run", "configs/experiments/two_link.yaml", "--samples", "0"], "samples"),
    (["run", "configs/experiments/two_link.yaml", "--parallel", "64"], "parallel"),
    (["run", "configs/experiments/two_link.yaml", "--bogus"], "unrecognized"),
    (["plot", "/nonexistent/results"], "summary.json"),
    (["plot"], "results"),
    (["learn"], "--arm"),
    (["learn", "--arm", "configs/arms/nope.yaml"], "nope.yaml"),
    (["learn", "--arm", "configs/arms/two_link.yaml", "--model", "gp"], "model"),
    (["learn", "--arm", "configs/arms/two_link.yaml", "--param", "k"], "KEY=VALUE"),
    (["learn", "--arm", "configs/arms/two_link.yaml", "--param", "k=0"], "k"),
    (["learn", "--arm", "configs/arms/two_link.yaml", "--param", "colour=red"], "colour"),
    (["learn", "--arm", "configs/arms/two_link.yaml", "--model", "llm", "--param", "k=2"], "dof + 1 = 3"),
    (["learn", "--arm", "configs/arms/two_link.yaml", "--samples", "0"], "--samples"),
    (["bench", "everything"], "invalid choice"),
]


@pytest.mark.parametrize("what,data", CONFIGS, ids=[c[0] for c in CONFIGS])
def test_bad_config_file_is_one_line_exit_2(tmp_path, capsys, what, data):
    cfg = tmp_path / "bad.yaml"
    cfg.write_text(yaml.safe_dump(data))
    assert main(["run", str(cfg), "--out", str(tmp_path / "out")]) == 2
    out, err = capsys.readouterr()
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("kin: error: ") and "allowed" in lines[0], err
    assert "Traceback" not in out + err
    assert not (tmp_path / "out").exists()  # rejected before anything started


@pytest.mark.parametrize("argv,words", COMMAND_LINES, ids=[" ".join(a) for a, _ in COMMAND_LINES])
def test_bad_command_line_is_one_line_exit_2(capsys, argv, words):
    assert main(argv) == 2
    out, err = capsys.readouterr()
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("kin: error: ") and words in lines[0], err
    assert "Traceback" not in out + err


def test_count_of_malformed_inputs():
    n = len(CONFIGS) + len(COMMAND_LINES)
    print(f"\nmalformed inputs through `kin`: {len(CONFIGS)} configs + {len(COMMAND_LINES)} command lines = {n}")
    assert n >= 30
