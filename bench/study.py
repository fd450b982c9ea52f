"""What the pure-code study scripts share: babbling on to each checkpoint, the reaching rate of
an answering model on the grid, the seed range of --seeds, key=value parameter flags, model
and mapping parameters checked before anything runs, and
paired differences through the library's interval (kin_eval.paired, the same t interval as
summary.json), so every bench measures and prints them one way.

    from study import babbled_to, key_values, paired_ci, print_paired, reach, seed_range   # bench/
"""

from __future__ import annotations

import numpy as np

from kin_eval.paired import paired_point

THRESHOLD_M = 0.01  # the evaluator's reaching threshold


def babbled_to(babbler, fk, checkpoints):
    """Babble on to each checkpoint in turn (cumulative sample counts); yields (index, count)
    once the babbler has reached it."""
    done = 0
    for c, n in enumerate(checkpoints):
        babbler.run(fk, n - done)
        done = n
        yield c, n


def reach(answerer, arm, goals) -> tuple[float, float]:
    """(reaching rate, mean error in m) of answerer's inverse on goals, measured on the arm."""
    err = np.linalg.norm(arm.fk(answerer.inverse_batch(goals)) - goals, axis=1)
    return float(np.mean(err < THRESHOLD_M)), float(err.mean())


def seed_range(text: str) -> range:
    """--seeds 'first-last' (inclusive) or one seed."""
    lo, _, hi = text.partition("-")
    return range(int(lo), int(hi or lo) + 1)


def key_values(text: str, flag: str) -> dict:
    """--flag key=value,...: ints, floats, null (None), else the string (the model or mapping
    checks them); a part without '=' ends the script with one line naming the flag."""
    out = {}
    for part in filter(None, text.split(",")):
        key, sep, value = part.partition("=")
        if not sep:
            raise SystemExit(f"{flag}: got {part!r}; allowed: key=value")
        if value == "null":
            out[key] = None
        elif value.lstrip("-").isdigit():
            out[key] = int(value)
        else:
            try:
                out[key] = float(value)
            except ValueError:
                out[key] = value
    return out


def checked_mapping(method: str, params: dict) -> dict:
    """params, once kin_transfer.mapping has accepted them for method (before any run starts);
    a refused one ends the script with the mapping's one-line error."""
    from kin_common.errors import ConfigError
    from kin_transfer.mapping import make_mapper

    try:
        make_mapper(method, **params)
    except ConfigError as e:
        raise SystemExit(f"--mapping-params: {e}") from None
    return params


def check_model_params(name: str, arm, params: dict, what: str) -> None:
    """End the script with the model's one-line error (prefixed by `what`) if kin_learner.models
    refuses these parameters for `name` on `arm`: checked once, before any run starts, not as a
    broken worker pool later."""
    from kin_common.errors import ConfigError
    from kin_learner.models import make_model

    try:
        make_model(name, arm.dof, arm.limits, **params)
    except (ConfigError, TypeError) as e:
        raise SystemExit(f"{what}: {e}") from None


def paired_ci(diffs) -> tuple[float, float, float]:
    """(mean, low, high) of per-seed differences, 95 % t interval; with no spread the interval
    is the mean itself (every seed the same difference), with one seed NaN (no interval)."""
    m, lo, hi, _ = paired_point(diffs)
    if np.isnan(lo) and np.asarray(diffs).size > 1:
        return m, m, m
    return m, lo, hi


def cells(d: np.ndarray) -> str:
    """'+m [lo, hi]' per column of d (seeds, checkpoints), space-separated."""
    return " ".join("{:+.3f} [{:+.3f}, {:+.3f}]".format(*paired_ci(col)) for col in np.asarray(d, float).T)


def print_paired(names: list[str], rates: np.ndarray, width: int) -> None:
    """One line per variant: mean rate per checkpoint, and for all but the first the paired
    difference to it over the seeds, mean [95 % t interval]; rates is (variants, seeds, checkpoints)."""
    for v, name in enumerate(names):
        line = f"{name:{width}s} " + " ".join(f"{r:.3f}" for r in rates[v].mean(axis=0))
        if v:
            line += "   diff " + cells(rates[v] - rates[0])
        print(line, flush=True)
