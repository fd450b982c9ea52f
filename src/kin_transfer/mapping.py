"""Choosing a mapping by name, for configs and the transfer node."""

from __future__ import annotations

from kin_common.errors import ConfigError
from kin_transfer.displacement import MotorDisplacement
from kin_transfer.lpa import LocalProcrustesAnalysis
from kin_transfer.procrustes import ProcrustesAnalysis

MAPPERS = {"lpa": LocalProcrustesAnalysis, "pa": ProcrustesAnalysis, "displacement": MotorDisplacement}


def make_mapper(method: str, **params):
    """An unfitted PA, LPA or displacement-field estimator; unknown methods or parameters raise ConfigError."""
    if method not in MAPPERS:
        raise ConfigError("method", method, " | ".join(MAPPERS))
    cls = MAPPERS[method]
    import inspect

    allowed = [p for p in inspect.signature(cls.__init__).parameters if p != "self"]
    for k in params:
        if k not in allowed:
            raise ConfigError(f"{method}.{k}", params[k], f"a parameter of {method}: {', '.join(allowed)}")
    return cls(**params)
