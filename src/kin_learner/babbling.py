"""Online goal babbling (Rolf, Steil & Gienger 2011; thesis Algorithm 2; algorithms.md 2).

`GoalBabbler` is a step-wise state machine so that a ROS node can send a command, wait for the
simulator's reply asynchronously and feed it back:

    cmd = babbler.next_command()          # idempotent until the reply is observed
    ... execute cmd, wait for the reached position ...
    babbler.observe(q_executed, x_reached) # adds the sample to the model, advances the state

`run(execute, n_samples)` drives the same loop synchronously (analytic arm in tests/benches).

The very first command is the home posture without noise; observing it seeds the model with
(q_home, x_home) and gives the start position of the first movement. Then, per movement: draw a
goal x* uniformly in the task box, walk T sub-targets x*_t = x_0 + (t/T)(x* - x_0) and command
q_t = clip(inverse(x*_t) + A x*_t + b). The noise (A, b) takes one normalised Gaussian-walk step
after every observation. With probability p_home a movement instead returns to q_home on a
straight joint-space line, without noise.

Goals: `goals="uniform"` draws them uniformly in the task box (Rolf 2011); `goals="interest"`
draws them from a competence-progress interest model over regions of the box
(kin_learner.interest, SAGG-RIAC in spirit) that scores every sub-target of a goal movement by
how close the robot got to it. `goals="frontier"` draws `frontier_candidates` goals uniformly
in the box and heads for the one whose nearest own sample is farthest away, up to
`frontier_reach` metres; past that the score falls again (reach - (d - reach)), so candidates far
beyond everything the robot has reached, which are likely out of reach, lose to the edges of
what it knows (docs/results.md, Exploration: a large gain on the ten-link arm, neutral to
slightly worse on the three-link one).

Verification visits (`verify`, with a checked transfer, kin_learner.trust): while the model
holds transferred samples that no own sample has tested yet, a share of the movements goes on
a straight joint-space line, without noise, to the posture of one of them, so that the robot's
own measurement there checks the transfer where it would otherwise not go (docs/results.md
section 6: measured no gain; off by default).

Motor babbling (`motor`): a share of the movements are T uniformly random postures within the
limits (`motor_path="jump"`, classic motor babbling: every sample an independent command) or a
noise-free joint line to one (`"line"`), instead of a goal movement. On arms with little
redundancy random postures cover the workspace faster than goals do; on very redundant arms
they waste samples in postures goal babbling never needs (docs/results.md, Exploration).

Determinism: all randomness comes from six generators spawned from `seed` (goals, noise,
home decisions, interest goals, verification visits, motor babbling; each later one is spawned after the ones
before it, so their streams and `goals="uniform"` babbling are what they were before it
existed). A command is planned once (the first next_command() after an observe(), which
may draw a new goal) and handed out again until it is observed; the noise walks and the state
advance in observe(). Inverse queries made on the model by an evaluator between steps do not
affect any of it (the models themselves are pure).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from kin_common import origins
from kin_common.errors import ConfigError
from kin_learner.interest import InterestModel

__all__ = ["GOALS", "MOTOR_PATHS", "GoalBabbler"]

_HOME, _GOAL, _RETURN, _VISIT, _MOTOR = "home", "goal", "return", "visit", "motor"  # kinds of movement
GOALS = ("uniform", "interest", "frontier")  # how goals are chosen
MOTOR_PATHS = ("jump", "line")  # motor movements: T random postures, or a joint line to one


def _number(name: str, value, low: float, low_open: bool = False) -> float:
    ok = isinstance(value, int | float | np.integer | np.floating) and not isinstance(value, bool)
    if not ok or not np.isfinite(value) or value < low or (low_open and value == low):
        raise ConfigError(name, value, f"a number {'>' if low_open else '>='} {low}")
    return float(value)


def _probability(name: str, value) -> float:
    p = _number(name, value, 0.0)
    if p > 1:
        raise ConfigError(name, value, "a probability in [0, 1]")
    return p


class GoalBabbler:
    """Goal babbling driver around a model with update(q, x) and inverse(x) (kin_learner.models).

    Args:
      model: the learner; observe() calls model.update(q, x).
      home: (d,) start posture, inside the limits.
      limits: (d, 2) joint limits; every command is clipped to them.
      bounds: (m, 2) task box [[xmin, xmax], [ymin, ymax]] the goals are drawn from.
      seed: int seed of all randomness.
      n_subtargets: T, sub-targets per movement.
      sigma: std of the exploration-noise entries (rad per m for A, rad for b).
      sigma_delta_ratio: step of the noise walk relative to sigma.
      p_home: probability that a movement returns home instead of heading to a goal.
      goals: "uniform", "interest" (active goal selection, kin_learner.interest) or
        "frontier" (the candidate goal farthest from the own samples, up to a reach).
      regions, window, uniform_share: the interest model's cells per task axis, competences
        kept per region, share of uniform goals (used with goals="interest").
      frontier_candidates, frontier_reach: candidate goals per movement and the distance (m)
        from the own samples that scores best (used with goals="frontier"; the model needs a
        `database`).
      verify: probability that a movement visits a transferred sample the robot has not
        tested yet (model.untested_sample, a kin_learner.trust.TrustedModel); 0: off.
      motor: probability that a movement which would go to a goal (no return home, no
        verification visit) is motor babbling instead; 0: off.
      motor_path: "jump" (T independent uniformly random postures) or "line" (a noise-free
        joint-space line to one uniformly random posture).
    """

    def __init__(
        self,
        model,
        home,
        limits,
        bounds,
        seed: int = 0,
        n_subtargets: int = 10,
        sigma: float = 0.05,
        sigma_delta_ratio: float = 0.1,
        p_home: float = 0.0,
        goals: str = "uniform",
        regions: int = 6,
        window: int = 12,
        uniform_share: float = 0.2,
        frontier_candidates: int = 8,
        frontier_reach: float = 0.2,
        verify: float = 0.0,
        motor: float = 0.0,
        motor_path: str = "jump",
    ):
        lim = np.array(limits, dtype=float)
        if lim.ndim != 2 or lim.shape[1] != 2 or np.any(lim[:, 0] > lim[:, 1]):
            raise ConfigError("limits", np.asarray(limits).tolist(), "(d, 2) pairs [lo, hi] with lo <= hi")
        d = lim.shape[0]
        home = np.array(home, dtype=float).reshape(-1)
        if home.shape != (d,) or np.any(home < lim[:, 0]) or np.any(home > lim[:, 1]):
            raise ConfigError("home", home.tolist(), f"{d} angles inside the joint limits")
        box = np.array(bounds, dtype=float)
        if box.ndim != 2 or box.shape[1] != 2 or not np.all(np.isfinite(box)) or np.any(box[:, 0] > box[:, 1]):
            raise ConfigError("bounds", np.asarray(bounds).tolist(), "(m, 2) finite pairs [lo, hi] with lo <= hi")
        if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
            raise ConfigError("seed", seed, "an int >= 0")
        if isinstance(n_subtargets, bool) or not isinstance(n_subtargets, int | np.integer) or n_subtargets < 1:
            raise ConfigError("n_subtargets", n_subtargets, "an int >= 1")
        self.sigma = _number("sigma", sigma, 0.0)
        self.sigma_delta_ratio = _number("sigma_delta_ratio", sigma_delta_ratio, 0.0)
        self.p_home = _probability("p_home", p_home)
        if goals not in GOALS:
            raise ConfigError("goals", goals, " or ".join(GOALS))
        if (isinstance(frontier_candidates, bool) or not isinstance(frontier_candidates, int | np.integer)
                or frontier_candidates < 1):
            raise ConfigError("frontier_candidates", frontier_candidates, "an int >= 1")
        self.frontier_candidates = int(frontier_candidates)
        self.frontier_reach = _number("frontier_reach", frontier_reach, 0.0, low_open=True)
        if goals == "frontier" and getattr(model, "database", None) is None:
            raise ConfigError("goals", goals, "uniform or interest for a model without a sample database")
        self.verify = _probability("verify", verify)
        if self.verify > 0 and not callable(getattr(model, "untested_sample", None)):
            raise ConfigError("verify", verify, "0 unless the model checks its transfer (transfer.trust)")
        self.motor = _probability("motor", motor)
        if motor_path not in MOTOR_PATHS:
            raise ConfigError("motor_path", motor_path, " or ".join(MOTOR_PATHS))
        self.motor_path = motor_path
        self.model = model
        self.limits, self.home, self.bounds = lim, home, box
        self.seed, self.n_subtargets = int(seed), int(n_subtargets)
        self.dof, self.task_dim = d, box.shape[0]
        goal_ss, noise_ss, home_ss, interest_ss, verify_ss, motor_ss = np.random.SeedSequence(self.seed).spawn(6)
        self._motor_rng = np.random.default_rng(motor_ss)
        self._goal_rng = np.random.default_rng(goal_ss)
        self._noise_rng = np.random.default_rng(noise_ss)
        self._home_rng = np.random.default_rng(home_ss)
        self._verify_rng = np.random.default_rng(verify_ss)
        self.goals = goals
        self.interest = None if goals != "interest" else InterestModel(
            box, np.random.default_rng(interest_ss), regions=regions, window=window, uniform_share=uniform_share)
        # E(x) = A x + b, entries ~ N(0, sigma^2).
        self.A = self._noise_rng.normal(0.0, self.sigma, (d, self.task_dim))
        self.b = self._noise_rng.normal(0.0, self.sigma, d)
        self.n_observed = 0
        self.q_last: np.ndarray | None = None  # last executed command
        self.x_last: np.ndarray | None = None  # last reached position
        self._kind = _HOME  # current movement
        self._start: np.ndarray | None = None  # x_0 of a goal movement, q_0 of a return
        self.goal: np.ndarray | None = None  # x* of the current goal movement
        self._step = 0  # sub-targets of the current movement already observed
        self._pending: np.ndarray | None = None  # command handed out, not yet observed
        self._pending_target: np.ndarray | None = None
        self._visit_q: np.ndarray | None = None  # q of the transferred sample a visit heads to

    @classmethod
    def for_arm(cls, model, arm, bounds=None, **kwargs) -> GoalBabbler:
        """Babbler for a kin_sim.Arm: its home and limits; bounds default to arm.task_bounds()."""
        return cls(model, arm.home, arm.limits, arm.task_bounds() if bounds is None else bounds, **kwargs)

    # -- the exploration noise ------------------------------------------------------------
    def noise(self, x) -> np.ndarray:
        """E(x) = A x + b at the current noise state (d,)."""
        return self.A @ np.asarray(x, dtype=float) + self.b

    def _walk_noise(self) -> None:
        # Normalised Gaussian walk: e <- sqrt(s^2 / (s^2 + sd^2)) (e + sd N(0, 1)) keeps var s^2.
        s2, sd = self.sigma**2, self.sigma_delta_ratio * self.sigma
        if s2 == 0:
            return
        shrink = np.sqrt(s2 / (s2 + sd**2))
        self.A = shrink * (self.A + sd * self._noise_rng.standard_normal(self.A.shape))
        self.b = shrink * (self.b + sd * self._noise_rng.standard_normal(self.b.shape))

    # -- the state machine ----------------------------------------------------------------
    @property
    def sub_target(self) -> np.ndarray | None:
        """Task-space sub-target of the pending command (None for home/return steps)."""
        return None if self._pending_target is None else self._pending_target.copy()

    def next_command(self) -> np.ndarray:
        """The next motor command (d,). Calling it again before observe() returns the same one."""
        if self._pending is None:
            self._pending, self._pending_target = self._plan()
        return self._pending.copy()

    def prefetch(self) -> bool:
        """While the pending command executes: let the model search ahead for the command after
        it, if that one is already known (the next sub-target of the same goal movement; a new
        movement depends on where this one ends). Changes no result. True if it prefetched."""
        if self._pending is None or self._kind != _GOAL or self._step + 1 >= self.n_subtargets:
            return False
        ahead = getattr(self.model, "prefetch_inverse", None)  # any model with inverse/update will do
        if ahead is None:
            return False
        frac = (self._step + 2) / self.n_subtargets  # what _plan computes after observe()
        ahead(self._start + frac * (self.goal - self._start), q_expected=self._pending)
        return True

    def _plan(self) -> tuple[np.ndarray, np.ndarray | None]:
        if self._kind == _HOME:
            return self.home.copy(), None
        if self._step >= self.n_subtargets:  # movement done: start the next one
            self._step = 0
            if self.p_home > 0 and self._home_rng.random() < self.p_home:
                self._kind, self._start, self.goal = _RETURN, self.q_last.copy(), None
            else:
                visit = self._verify_sample()
                if visit is not None:  # a noise-free line to an untested transferred posture
                    self._kind, self._start, self.goal = _VISIT, self.q_last.copy(), None
                    self._visit_q = visit[0]
                elif self.motor > 0 and self._motor_rng.random() < self.motor:
                    self._kind, self._start, self.goal = _MOTOR, self.q_last.copy(), None
                    self._visit_q = self._motor_rng.uniform(self.limits[:, 0], self.limits[:, 1])
                else:
                    self._kind, self._start = _GOAL, self.x_last.copy()
                    self.goal = self._draw_goal()
        frac = (self._step + 1) / self.n_subtargets
        if self._kind == _RETURN:
            return self._start + frac * (self.home - self._start), None
        if self._kind == _MOTOR and self.motor_path == "jump":
            return self._motor_rng.uniform(self.limits[:, 0], self.limits[:, 1]), None
        if self._kind in (_VISIT, _MOTOR):  # a noise-free joint line, ending exactly on its posture
            # (a visit's is the probe's test point)
            q = self._visit_q.copy() if self._step + 1 == self.n_subtargets else self._start + frac * (self._visit_q - self._start)
            return np.clip(q, self.limits[:, 0], self.limits[:, 1]), None
        target = self._start + frac * (self.goal - self._start)
        q = self.model.inverse(target) + self.noise(target)
        return np.clip(q, self.limits[:, 0], self.limits[:, 1]), target

    def _draw_goal(self) -> np.ndarray:
        if self.interest is not None:
            return self.interest.sample()
        lo, hi = self.bounds[:, 0], self.bounds[:, 1]
        if self.goals == "uniform":
            return self._goal_rng.uniform(lo, hi)
        cand = self._goal_rng.uniform(lo, hi, size=(self.frontier_candidates, self.task_dim))
        db = self.model.database
        own = db.x[db.origin != origins.TRANSFERRED]  # measured on this robot (own, correspondence)
        if own.shape[0] == 0:
            return cand[0]
        # nearest own sample per candidate, once per movement (every T samples): n distances per
        # candidate, one candidate at a time to keep the memory at n (the database's index also
        # holds transferred samples, which are not where the robot has been)
        d = np.sqrt([((own - c) ** 2).sum(axis=1).min() for c in cand])
        reach = self.frontier_reach
        return cand[int(np.argmax(np.where(d <= reach, d, 2.0 * reach - d)))]

    def _verify_sample(self) -> tuple[np.ndarray, np.ndarray] | None:
        # Drawn only while the model holds untested transferred samples, from a generator of
        # its own: without a transfer, babbling (and its uniform or interest goals) is unchanged.
        if self.verify == 0:
            return None
        return self.model.untested_sample(self._verify_rng, share=self.verify)

    def observe(self, q_executed, x_reached) -> int:
        """Feed back the executed command and the reached position; returns the model index."""
        if self._pending is None:
            raise RuntimeError("observe() without a pending command: call next_command() first")
        q = np.array(q_executed, dtype=float).reshape(-1)
        x = np.array(x_reached, dtype=float).reshape(-1)
        if q.shape != (self.dof,) or x.shape != (self.task_dim,):
            raise ValueError(f"q_executed, x_reached: got shapes {q.shape}, {x.shape}; allowed: ({self.dof},), ({self.task_dim},)")
        index = self.model.update(q, x)
        if self.interest is not None and self._pending_target is not None:
            self.interest.record(self._pending_target, x)
        self.q_last, self.x_last = q, x
        self._pending = self._pending_target = None
        self.n_observed += 1
        if self._kind == _HOME:  # seeded; the first goal movement starts from here
            self._kind, self._step = _GOAL, self.n_subtargets
        else:
            self._step += 1
        self._walk_noise()
        return index

    def run(self, execute: Callable[[np.ndarray], np.ndarray], n_samples: int) -> None:
        """Synchronously collect n_samples more samples, execute(q) -> reached x (the first
        sample of a fresh babbler is the home posture)."""
        for _ in range(int(n_samples)):
            q = self.next_command()
            self.observe(q, execute(q))

    # -- resuming -----------------------------------------------------------------------------
    def state_dict(self) -> dict:
        """Exploration state as plain Python values (JSON-able); the model is not included."""

        def arr(a):
            return None if a is None else np.asarray(a).tolist()

        return {
            "seed": self.seed,
            "rng": [g.bit_generator.state for g in (self._goal_rng, self._noise_rng, self._home_rng)],
            "A": arr(self.A), "b": arr(self.b),
            "n_observed": self.n_observed, "q_last": arr(self.q_last), "x_last": arr(self.x_last),
            "kind": self._kind, "start": arr(self._start), "goal": arr(self.goal), "step": self._step,
            "pending": arr(self._pending), "pending_target": arr(self._pending_target),
            "interest": None if self.interest is None else self.interest.state_dict(),
            "verify_rng": self._verify_rng.bit_generator.state, "visit_q": arr(self._visit_q),
            "motor_rng": self._motor_rng.bit_generator.state,
        }

    def load_state_dict(self, state: dict) -> None:
        def arr(a):
            return None if a is None else np.array(a, dtype=float)

        for g, s in zip((self._goal_rng, self._noise_rng, self._home_rng), state["rng"], strict=True):
            g.bit_generator.state = s
        self.seed = int(state["seed"])
        self.A, self.b = arr(state["A"]), arr(state["b"])
        self.n_observed = int(state["n_observed"])
        self.q_last, self.x_last = arr(state["q_last"]), arr(state["x_last"])
        self._kind, self._start, self.goal = state["kind"], arr(state["start"]), arr(state["goal"])
        self._step = int(state["step"])
        self._pending, self._pending_target = arr(state["pending"]), arr(state["pending_target"])
        if state.get("verify_rng") is not None:
            self._verify_rng.bit_generator.state = state["verify_rng"]
        self._visit_q = arr(state.get("visit_q"))
        if state.get("motor_rng") is not None:
            self._motor_rng.bit_generator.state = state["motor_rng"]
        if self.interest is not None and state.get("interest") is not None:
            self.interest.load_state_dict(state["interest"])

    def resume_from(self, q_last, x_last, n_observed: int = 0) -> None:
        """Continue after a restart whose model was restored from a store: the next movement
        starts at the last stored sample instead of seeding the model with home again."""
        q = np.array(q_last, dtype=float).reshape(-1)
        x = np.array(x_last, dtype=float).reshape(-1)
        if q.shape != (self.dof,) or x.shape != (self.task_dim,):
            raise ValueError(f"q_last, x_last: got shapes {q.shape}, {x.shape}; allowed: ({self.dof},), ({self.task_dim},)")
        self.q_last, self.x_last = q, x
        self.n_observed = int(n_observed)
        self._kind, self._step = _GOAL, self.n_subtargets  # the next command starts a new movement
        self._pending = self._pending_target = None
