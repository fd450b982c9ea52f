"""Correspondence pairs for transfer (Makondo & Rosman 2019, Algorithm 1), pure helpers.

The target babbles for T_guided samples and logs (q, x_t); the source executes the same motor
commands (the robots share the motor space) and logs x_s. Pairs: z_s = (q_s, x_s), z_t = (q, x_t).

Different numbers of joints: sharing a motor space needs equal dof, so by default a mismatch is
an error. `source_commands(..., dof_mismatch="truncate_pad")` is the explicit opt-out: the
source runs the target command's first d_s joints, padded with `pad_value` if the source has
more joints; z_s then holds that source command (not the target's), so the pairs stay truthful.
"""

from __future__ import annotations

import numpy as np

from kin_common.errors import ConfigError
from kin_transfer.procrustes import TransferFitError, join_joint

DOF_MISMATCH = ("error", "truncate_pad")


def _arr(a, name: str) -> np.ndarray:
    arr = np.asarray(a, dtype=float)
    if arr.ndim != 2 or arr.shape[0] == 0:
        raise TransferFitError(f"{name}: got shape {arr.shape}; need (T_guided, columns) with T_guided >= 1")
    if not np.all(np.isfinite(arr)):
        raise TransferFitError(f"{name}: contains NaN or inf")
    return arr


def source_commands(q_target, source_dof: int, *, dof_mismatch: str = "error", pad_value: float = 0.0,
                    lower=None, upper=None) -> np.ndarray:
    """The commands the source executes for the target's commands q_target (T, d_t).

    Equal dof: q_target itself. Otherwise dof_mismatch="error" raises TransferFitError and
    "truncate_pad" keeps the first source_dof joints / pads with pad_value. With lower/upper
    (the source's joint limits) the result is clipped, as the source would execute it.
    """
    q = _arr(q_target, "q_target")
    if isinstance(source_dof, bool) or not isinstance(source_dof, int | np.integer) or source_dof < 1:
        raise ConfigError("source_dof", source_dof, "an int >= 1")
    if dof_mismatch not in DOF_MISMATCH:
        raise ConfigError("dof_mismatch", dof_mismatch, " | ".join(DOF_MISMATCH))
    d_t = q.shape[1]
    if d_t != source_dof:
        if dof_mismatch == "error":
            raise TransferFitError(
                f"the source ({source_dof} joints) cannot execute the target's {d_t}-joint commands: "
                "shared-motor-space correspondences need equal dof (or dof_mismatch='truncate_pad')")
        q = q[:, :source_dof] if d_t > source_dof else np.hstack(
            [q, np.full((q.shape[0], source_dof - d_t), float(pad_value))])
    else:
        q = q.copy()
    if lower is not None or upper is not None:
        q = np.clip(q, -np.inf if lower is None else lower, np.inf if upper is None else upper)
    return q


def build_pairs(q_target, x_target, x_source, *, q_source=None, t_guided: int | None = None
                ) -> tuple[np.ndarray, np.ndarray]:
    """z_s = (q_source, x_source), z_t = (q_target, x_target), one row per guided command.

    q_source defaults to q_target (shared motor space); pass source_commands(...) output when the
    source ran something else (clipped or truncated/padded). t_guided keeps the first T rows.
    """
    qt, xt, xs = _arr(q_target, "q_target"), _arr(x_target, "x_target"), _arr(x_source, "x_source")
    qs = qt if q_source is None else _arr(q_source, "q_source")
    n = {qt.shape[0], xt.shape[0], xs.shape[0], qs.shape[0]}
    if len(n) != 1:
        raise TransferFitError(
            f"q_target, x_target, x_source, q_source must have one row per command: got "
            f"{qt.shape[0]}, {xt.shape[0]}, {xs.shape[0]}, {qs.shape[0]} rows")
    if t_guided is not None:
        if isinstance(t_guided, bool) or not isinstance(t_guided, int | np.integer) or not 1 <= t_guided:
            raise ConfigError("t_guided", t_guided, "None or an int >= 1")
        if t_guided > qt.shape[0]:
            raise TransferFitError(f"t_guided = {t_guided} but only {qt.shape[0]} guided samples were given")
        qt, xt, xs, qs = qt[:t_guided], xt[:t_guided], xs[:t_guided], qs[:t_guided]
    return join_joint(qs, xs), join_joint(qt, xt)
