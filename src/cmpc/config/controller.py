"""Cost weights, horizon and controller configuration (paper eqs. 5a-5b, Section III)."""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass, field, replace
from enum import Enum

import numpy as np

from cmpc.checks import check_int, check_real
from cmpc.config.estimation import EstimatorConfig
from cmpc.config.longitudinal import LeadBraking, LongitudinalConfig, PopOut
from cmpc.physics.road import RoadEdges
from cmpc.physics.vehicle import GRAVITY, SLIP_MIN_SPEED
from cmpc.solvers.registry import DEFAULT_BACKEND
from cmpc.solvers.settings import BackendSettings, default_settings

__all__ = [
    "Hold", "Horizon", "Weights", "Linearization", "Stage0Steer", "Contingency", "ControllerConfig",
    "LongitudinalConfig", "PopOut", "LeadBraking", "SLACK_PRIORITY_SCOPES",
    "DEFAULT_PREVIEW_MULTIPLE",
]

SLACK_PRIORITY_SCOPES = ("all", "contingencies")
"""Values of :attr:`Weights.slack_priority_scope`: which trajectories take the relative slacks."""

# The horizon rule's default multiple (ControllerConfig.preview_multiple None, the steering MPC):
# the horizon covers twice the smallest radius the lowest modelled friction holds at the top
# speed. The paper's 12.2 s covers 2.4 such radii on its iced turn, so the rule leaves the
# reference turns as they are (docs/design.md, "The contingency's reach").
DEFAULT_PREVIEW_MULTIPLE = 2.0

# The horizon rule's multiple is at most this (ten times the smallest radius the friction holds:
# far beyond any measured use; it bounds the stages a file can ask for).
_MAX_PREVIEW_MULTIPLE = 10.0
# Stages the horizon rule may append a horizon up to (600 s of 0.3 s stages, far past any use; a
# file may still give up to MAX_STAGES of cmpc.scenarios.sections itself): beyond it a speed or
# friction asks for a QP no control step solves in time.
MAX_RULE_STAGES = 2_000
# The slack priority ladder's factor F is at most this: the road edge's relative price is F^3.
MAX_SLACK_PRIORITY = 1000.0
# Successive linearizations a step can ask for (first step and sequential linearization).
MAX_ITERATIONS = 100


class Hold(Enum):
    """How the input varies over one horizon stage."""

    ZOH = "zoh"  # constant delta[k] over the stage
    FOH = "foh"  # linear ramp from delta[k] to delta[k+1]


@dataclass(frozen=True)
class Horizon:
    """Variable-step prediction horizon.

    Parameters
    ----------
    dts : tuple of float, length N
        Stage lengths [s].
    holds : tuple of Hold, length N
        Input hold of each stage.
    """

    dts: tuple[float, ...]
    holds: tuple[Hold, ...]

    def __post_init__(self) -> None:
        raw_dts, raw_holds = tuple(self.dts), tuple(self.holds)
        for d in raw_dts:
            if not isinstance(d, numbers.Real) or isinstance(d, (bool, np.bool_)):
                raise ValueError(f"Horizon.dts must be numbers, got {d!r}")
        dts = tuple(float(d) for d in raw_dts)
        holds = []
        for h in raw_holds:
            try:
                holds.append(Hold(h))
            except ValueError:
                valid = ", ".join(repr(m.value) for m in Hold)
                raise ValueError(
                    f"Horizon.holds must be Hold members ({valid}), got {h!r}"
                ) from None
        holds = tuple(holds)
        object.__setattr__(self, "dts", dts)
        object.__setattr__(self, "holds", holds)
        if len(dts) == 0:
            raise ValueError("Horizon.dts must have at least one stage, got none")
        if len(holds) != len(dts):
            raise ValueError(
                f"Horizon.holds must have one entry per stage ({len(dts)}), got {len(holds)}"
            )
        bad = [d for d in dts if not math.isfinite(d) or d <= 0]
        if bad:
            raise ValueError(f"Horizon.dts must all be finite and > 0, got {bad[0]}")
        # Read-only arrays for the per-step code (discretize), built once: the horizon is frozen.
        dt = np.array(dts)
        foh = np.array([h is Hold.FOH for h in holds])
        foh[-1] = False  # the last stage holds delta[N-1]: delta[N] is not a variable
        for arr in (dt, foh):
            arr.setflags(write=False)
        object.__setattr__(self, "_dt", dt)
        object.__setattr__(self, "_foh", foh)

    @classmethod
    def two_rate(
        cls,
        n_short: int = 10,
        dt_short: float = 0.02,
        n_long: int = 40,
        dt_long: float = 0.3,
        long_hold: Hold = Hold.FOH,
    ) -> "Horizon":
        """Short ZOH stages followed by long stages (default: the paper's 10 x 20 ms + 40 x 300 ms).

        Parameters
        ----------
        n_short, n_long : int
            Number of short and of long stages (their sum at least 1).
        dt_short, dt_long : float
            Their lengths [s].
        long_hold : Hold
            Input hold of the long stages (the short ones hold the input constant).
        """
        for name, n in (("n_short", n_short), ("n_long", n_long)):
            if not isinstance(n, int) or isinstance(n, bool) or n < 0:
                raise ValueError(f"Horizon.{name} must be an integer >= 0, got {n!r}")
        if n_short + n_long == 0:
            raise ValueError("Horizon needs n_short + n_long >= 1, got 0 stages")
        return cls(
            dts=(dt_short,) * n_short + (dt_long,) * n_long,
            holds=(Hold.ZOH,) * n_short + (Hold(long_hold),) * n_long,
        )

    @property
    def n(self) -> int:
        """Number of stages N."""
        return len(self.dts)

    @property
    def dt(self) -> np.ndarray:
        """Stage lengths [s], shape (N,)."""
        return self._dt.copy()

    @property
    def node_times(self) -> np.ndarray:
        """Node times relative to the horizon start [s], shape (N+1,)."""
        return np.concatenate(([0.0], np.cumsum(self.dts)))

    @property
    def foh_mask(self) -> np.ndarray:
        """True where a stage couples delta[k] and delta[k+1] (FOH and not the last stage)."""
        return self._foh.copy()

    @property
    def length(self) -> float:
        """Total look-ahead time [s]."""
        return float(sum(self.dts))


@dataclass(frozen=True)
class Weights:
    """Cost weights of (5a)-(5b).

    The defaults are the paper's, with cmpc's additions: the steering-envelope slack, the
    proximal terms (docs/design.md, "Steering smoothness") and the contingencies' relative
    slacks (``slack_priority``; "The contingency's reach") and the contingency's tail
    (``r_slew_contingency_tail``, ``q_contingency_path``; "The contingency's tail").
    ``Weights(slack_priority=0)`` prices every slack as the paper does (and ``stab_priority_start``,
    which only moves where relative prices start, then changes nothing); with
    ``r_slew_contingency_tail=0, q_contingency_path=0`` as well the contingency's cost is the
    paper's terminal one (plus the proximal terms).
    """

    q_dpsi: float = 1.0  # heading error [1/rad^2]
    q_e: float = 1.0  # lateral error [1/m^2]
    r_slew: float = 0.01  # nominal steer change [1/rad^2]
    w_stab: float = 50.0  # stability slack [1/unit]
    w_env: float = 500.0  # environment slack [1/m]
    w_steer: float = 5000.0  # steering-envelope slack [1/rad] (our addition, see module doc)
    q_uy: float = 0.0  # optional lateral-speed cost
    q_r: float = 0.0  # optional yaw-rate cost
    # Contingency steer change [1/rad^2] (0: the paper, whose contingency cost is terminal). A
    # price on the moves damps the ripple a contingency's plan can pass from step to step, but
    # any price (0.03 to 1 measured) also makes the shared command lag the nominal where the
    # contingency is indifferent (docs/design.md, "The contingency's reach"), so it is off.
    r_slew_contingency: float = 0.0
    # The contingency's tail (docs/design.md, "The contingency's tail"). Past the proximal window
    # a contingency's inputs were free where it is indifferent (its cost is terminal), and the plan
    # shift interpolates them into the proximal reference of the last short stage, from where the
    # proximal term carries them to the shared input, one stage per step: a ripple of the command.
    # r_slew_contingency_tail prices its moves into the inputs k > prox_stages,
    # r (delta^k - delta^(k-1))^2 [1/rad^2] (0: none), which makes them determinate; alone it
    # picks the plan of fewest moves, which the shared input then follows (a lag), so
    # q_contingency_path adds the path-tracking cost at the contingency's nodes 1..N-1, this
    # fraction of the nominal's Q (0: the paper's terminal cost only): a tie-break toward the path.
    r_slew_contingency_tail: float = 1.0
    q_contingency_path: float = 0.01
    # Proximal term r (delta^k - delta_lin^k)^2 on contingency inputs k = 1..prox_stages, delta_lin
    # the linearization point (cmpc's addition, 0: the paper's cost); see docs/design.md,
    # "Steering smoothness".
    r_prox_contingency: float = 10000.0  # [1/rad^2]
    prox_stages: int = 10  # inputs after the shared one that the proximal term covers
    r_prox_nominal: float = 0.0  # the same proximal term on CMPC's nominal [1/rad^2] (0: none; DMPC: r_prox_dmpc)
    # The proximal term on the shared delta^0, r (delta^0 - delta_lin_j^0)^2 for each trajectory j
    # with a proximal term (0: none) [1/rad^2]; it keeps delta^0 off the vertices of its slew
    # window where linearly priced slacks leave the cost nearly linear in it (docs/design.md,
    # "Steering smoothness"; its size, 1e6, in "The shared input's proximal term"). The
    # longitudinal QP has its own, LongitudinalConfig.r_prox_shared.
    r_prox_shared: float = 1000000.0
    # Relative slacks priced by priority (docs/design.md, "Relative slacks priced by priority"
    # and "The contingency's reach"): 0 keeps the absolute slacks priced w_stab, w_env, w_steer;
    # F > 1 measures a slack as a fraction of the bound it relaxes and prices it q_e L^2 F^rank
    # at each node (L the CG corridor's half-width there, rank 1 steering envelope, 2 stability
    # envelope, 3 road edge) on the trajectories slack_priority_scope names; there w_stab, w_env
    # and w_steer are unused, and the reported slacks (max_slack_stab, ...) are fractions. The
    # default, F = 10 on the contingencies, keeps a contingency's constraints above the
    # nominal's tracking whatever the turn's size. The longitudinal MPC keeps absolute prices.
    slack_priority: float = 10.0
    # Which trajectories take the relative slacks of slack_priority: "contingencies" (the
    # default: the nominal, and so DMPC, keeps the paper's absolute prices w_stab, w_env,
    # w_steer) or "all".
    slack_priority_scope: str = "contingencies"
    # With relative slacks, no price below slack_floor times the absolute one, w b per fraction of
    # the bound b (w_stab, w_env, w_steer): the relative prices raise the paper's where the turn's
    # scale has made them cheap against the tracking, and never lower them (0: no floor).
    slack_floor: float = 1.0
    # Where a trajectory's relative stability slack takes its priority price: at the nodes after
    # this time [s]. At the nodes up to it the price is the paper's, w_stab b per fraction of the
    # bound b: those states follow from the measured one and a steer that moves 0.4 deg a stage,
    # and a priority price on their envelope made delta^0 a deadbeat feedback on the measured yaw
    # rate, which chattered at the slew limit (docs/design.md, "The contingency's first stages").
    # 0.2 s: the paper's 10 stages of 20 ms. 0: the priority price at every node.
    stab_priority_start: float = 0.2
    # Cost r ((delta^0 - delta^-1) - (delta^-1 - delta^-2))^2 on the change of the shared move
    # from the last one (0: none); see docs/design.md, "Steering smoothness".
    r_move_change: float = 0.0  # [1/rad^2]
    # Quadratic parts of the slack prices, w s + w_quad s^2 per node (still an exact penalty:
    # the price of the first unit of violation stays w, so a plan the linear prices keep inside
    # every envelope is kept; 0: the paper's linear prices); see docs/design.md, "Steering smoothness".
    w_stab_quad: float = 0.0  # [1/unit^2]
    w_env_quad: float = 0.0  # [1/m^2]
    w_steer_quad: float = 0.0  # [1/rad^2]
    # The proximal term on the nominal when it is the only trajectory (DMPC), in place of
    # r_prox_nominal: r (delta^k - delta_lin^k)^2 on its inputs 1..prox_stages and r_prox_shared
    # on delta^0, as on a contingency of CMPC (0: none) [1/rad^2]; see docs/design.md,
    # "Steering smoothness" (DMPC's plans).
    r_prox_dmpc: float = 30000.0

    def __post_init__(self) -> None:
        if self.slack_priority_scope not in SLACK_PRIORITY_SCOPES:
            valid = ", ".join(repr(v) for v in SLACK_PRIORITY_SCOPES)
            raise ValueError(f"Weights.slack_priority_scope must be one of {valid}, got {self.slack_priority_scope!r}")
        for name in self.__dataclass_fields__:
            if name == "slack_priority_scope":
                continue
            v = getattr(self, name)
            if not isinstance(v, (int, float)) or isinstance(v, bool) or not math.isfinite(v) or v < 0:
                raise ValueError(f"Weights.{name} must be a finite number >= 0, got {v!r}")
        if self.r_slew <= 0:
            raise ValueError(f"Weights.r_slew must be > 0 (it makes delta^0 unique), got {self.r_slew}")
        if self.slack_priority != 0 and not self.slack_priority > 1:
            raise ValueError(f"Weights.slack_priority must be 0 (absolute slack prices) or > 1, got {self.slack_priority}")
        if self.slack_priority > MAX_SLACK_PRIORITY:
            raise ValueError(f"Weights.slack_priority must be at most {MAX_SLACK_PRIORITY:g} (the road edge's "
                             f"price is its cube), got {self.slack_priority:g}")
        if self.slack_priority > 0 and self.q_e <= 0:
            raise ValueError("Weights.q_e must be > 0 with slack_priority > 0 (the relative slack prices are "
                             "in units of q_e); set slack_priority = 0 for absolute prices")
        if not isinstance(self.prox_stages, int):
            raise ValueError(f"Weights.prox_stages must be an integer >= 0, got {self.prox_stages!r}")

    @property
    def relative_slacks(self) -> bool:
        """True when the slacks are fractions of their bounds, priced by :attr:`slack_priority`."""
        return self.slack_priority > 0

    def relative_for(self, contingency: bool) -> bool:
        """True when a nominal (``contingency`` False) or a contingency trajectory takes relative slacks.

        Parameters
        ----------
        contingency : bool
            The trajectory is a contingency.
        """
        return self.relative_slacks and (contingency or self.slack_priority_scope == "all")

    def slack_price_factors(self) -> tuple[float, float, float]:
        """Relative prices of ``(s_stab, s_env, s_steer)`` per ``q_e L^2``: ``(F^2, F^3, F)``."""
        f = self.slack_priority
        return (f**2, f**3, f)

    @property
    def q_diag(self) -> np.ndarray:
        """Diagonal of Q over ``[uy, r, dpsi, e]``."""
        return np.array([self.q_uy, self.q_r, self.q_dpsi, self.q_e])


class Linearization(Enum):
    """Where in each stage the model is linearized: END or MID; START diverges.

    See docs/design.md, "Prediction model".

    MID is the default, by measurement: on the iced turn at radius 16.5 m +-10 % and speed
    5 m/s +-5 % (9 combinations), CMPC linearized at the stage END left the road in 5 of 9
    (by 1.1-3.5 m, e.g. 1.9 m at 18.15 m / 5 m/s, where the contingency's successive
    linearization alternated between two plans from step to step); linearized at the MIDDLE it
    stayed on the road in 8 of 9 and left it by 0.70 m at 14.85 m / 5.25 m/s, where even the
    widest line needs more friction than ice has (DMPC: 5.37 m). On the nominal radius and
    speed both give the same outcome.
    """

    END = "end"
    MID = "mid"
    START = "start"


class Stage0Steer(Enum):
    """The steer of every trajectory's stage-0 operating point (``delta^0`` is one variable).

    See docs/design.md, "Steering smoothness". LAST_TWO is the default: each plan's own shifted
    value (PLAN) differs between the trajectories and alternated with the command, and so did
    the stage-0 tire slope, a period-2 loop through the linearization; the applied steer alone
    (APPLIED) still moves with the command; the mean of the last two commands is constant on a
    period-2 alternation.
    """

    LAST_TWO = "last_two"  # mean of the last two commands (the applied steer until there are two)
    APPLIED = "applied"  # the applied steer
    PLAN = "plan"  # each trajectory's shifted plan (its previous delta^1)


@dataclass(frozen=True)
class Contingency:
    """One contingency trajectory: the friction it assumes and, optionally, its own road edges.

    ``edges`` replaces the road's edges for this trajectory only (an obstacle that may enter the
    road narrows it over an s-range). With the longitudinal MPC a contingency may also assume an
    obstacle: ``pop_out`` (a region that may be occupied from a time on) or ``lead_brakes`` (the
    car ahead brakes hard from now on); both need ``ControllerConfig.longitudinal``.
    """

    mu: float
    edges: RoadEdges | None = None
    name: str = ""
    pop_out: PopOut | None = None
    lead_brakes: LeadBraking | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "mu", check_real("Contingency", "mu", self.mu, gt=0, le=2))
        if self.edges is not None and not isinstance(self.edges, RoadEdges):
            raise ValueError(f"Contingency.edges must be a RoadEdges or None, got {type(self.edges).__name__}")
        if self.pop_out is not None and not isinstance(self.pop_out, PopOut):
            raise ValueError(f"Contingency.pop_out must be a PopOut or None, got {type(self.pop_out).__name__}")
        if self.lead_brakes is not None and not isinstance(self.lead_brakes, LeadBraking):
            raise ValueError(
                f"Contingency.lead_brakes must be a LeadBraking or None, got {type(self.lead_brakes).__name__}"
            )

    @property
    def kind(self) -> str:
        """``"pop_out"``, ``"lead_brakes"`` or ``"friction"`` (neither obstacle)."""
        if self.pop_out is not None:
            return "pop_out"
        if self.lead_brakes is not None:
            return "lead_brakes"
        return "friction"


@dataclass(frozen=True)
class ControllerConfig:
    """Everything the controller is built from, apart from the vehicle, road and speed.

    ``contingency_probability`` (one ``P_i`` in (0, 1) per contingency, sum < 1) weights the
    cost by how likely each contingency is: ``J = (1 - sum P_i) J_nom + sum P_i J_i``, every
    part of a trajectory's cost (tracking, slew and slack prices) scaled by its weight. None,
    the default, is the paper's unweighted sum ``J_nom + sum J_i`` (see docs/design.md,
    'Probability-weighted cost').

    ``friction_estimation`` turns on the online friction estimator (``estimator``, see
    :mod:`cmpc.mpc.friction`): while it detects low friction, the nominal trajectory models the
    estimated friction instead of ``nominal_mu`` (docs/design.md, 'Friction estimation').
    """

    nominal_mu: float = 0.25
    contingencies: tuple[Contingency, ...] = ()
    horizon: Horizon = field(default_factory=Horizon.two_rate)
    weights: Weights = field(default_factory=Weights)
    control_period: float = 0.02  # [s]
    backend: str = DEFAULT_BACKEND
    # None: the backend's own defaults (cmpc.solvers.settings.default_settings)
    backend_settings: BackendSettings | None = None
    band_fraction: float = 0.95  # front slip kept where Fiala reaches this share of its peak
    linearization: Linearization = Linearization.MID
    init_iterations: int = 5  # successive linearizations on the first step
    max_consecutive_failures: int = 5
    friction_circle: bool = False
    small_angle_kinematics: bool = False
    stage0_steer: Stage0Steer = Stage0Steer.LAST_TWO
    contingency_probability: tuple[float, ...] | None = None
    friction_estimation: bool = False  # estimate the friction online; the nominal uses it on low mu
    estimator: EstimatorConfig = field(default_factory=EstimatorConfig)
    # Linearize about the mean of the last two plans, both shifted to now (docs/design.md,
    # "Steering smoothness"); False: about the last plan alone (the plain successive linearization).
    average_linearization: bool = True
    # Sequential linearization within a step (docs/design.md, "Sequential linearization"): up to
    # sqp_iterations QP solves a step, each about the last solution, until the plans change by
    # less than both tolerances or the step has spent sqp_budget. 1: one solve a step.
    sqp_iterations: int = 1
    sqp_tolerance_deg: float = 0.01  # [deg] largest steer change of any plan between two passes
    sqp_tolerance_m: float = 0.01  # [m] largest lateral-position change of any plan
    sqp_budget: float = 0.010  # [s] no pass starts that would end after this much of the step
    # Horizon rule (docs/design.md, "Sequential linearization" and "The contingency's reach"):
    # with preview_multiple k > 0 the controller appends stages like the horizon's last until it
    # covers k V^2 / (mu g), V the top speed of the profile and mu the lowest friction of any
    # trajectory. 0: the horizon as given. None (the default) is DEFAULT_PREVIEW_MULTIPLE for
    # the steering MPC and 0 with longitudinal = true (the longitudinal MPC keeps its horizon).
    preview_multiple: float | None = None
    longitudinal: bool = False  # plan the speed too: state + (ux, s), input + fx
    speed_planning: LongitudinalConfig = field(default_factory=LongitudinalConfig)

    def __post_init__(self) -> None:
        object.__setattr__(self, "contingencies", tuple(self.contingencies))
        if self.backend_settings is None:
            object.__setattr__(self, "backend_settings", default_settings(self.backend))
        elif not isinstance(self.backend_settings, BackendSettings):
            raise ValueError(f"ControllerConfig.backend_settings must be a BackendSettings or None, "
                             f"got {type(self.backend_settings).__name__}")
        self._check_probability()
        object.__setattr__(self, "linearization", Linearization(self.linearization))
        try:
            object.__setattr__(self, "stage0_steer", Stage0Steer(self.stage0_steer))
        except ValueError:
            valid = ", ".join(repr(m.value) for m in Stage0Steer)
            raise ValueError(f"ControllerConfig.stage0_steer must be one of {valid}, got {self.stage0_steer!r}") from None
        own = "ControllerConfig"
        object.__setattr__(self, "nominal_mu", check_real(own, "nominal_mu", self.nominal_mu, gt=0, le=2))
        for c in self.contingencies:
            if not isinstance(c, Contingency):
                raise ValueError(f"ControllerConfig.contingencies must hold Contingency objects, got {c!r}")
        check_real(own, "control_period", self.control_period, gt=0, le=1.0, unit="s")
        # the useful band reaches at least half the tire's peak force (below it the plans cannot turn)
        check_real(own, "band_fraction", self.band_fraction, ge=0.5, lt=1)
        for name in ("init_iterations", "max_consecutive_failures", "sqp_iterations"):
            check_int(own, name, getattr(self, name), ge=1)
        for name in ("init_iterations", "sqp_iterations"):
            if getattr(self, name) > MAX_ITERATIONS:
                raise ValueError(f"ControllerConfig.{name} must be at most {MAX_ITERATIONS}, got {getattr(self, name)}")
        for name, unit, lower in (("sqp_tolerance_deg", "deg", {"ge": 0}), ("sqp_tolerance_m", "m", {"ge": 0}),
                                  ("sqp_budget", "s", {"gt": 0})):
            object.__setattr__(self, name, check_real(own, name, getattr(self, name), unit=unit, **lower))
        if self.preview_multiple is not None:
            object.__setattr__(self, "preview_multiple", check_real(own, "preview_multiple", self.preview_multiple,
                                                                    ge=0, le=_MAX_PREVIEW_MULTIPLE))
        if not isinstance(self.friction_estimation, bool):
            raise ValueError(f"ControllerConfig.friction_estimation must be true or false, got {self.friction_estimation!r}")
        if not isinstance(self.estimator, EstimatorConfig):
            raise ValueError(f"ControllerConfig.estimator must be an EstimatorConfig, got {type(self.estimator).__name__}")
        if not isinstance(self.average_linearization, bool):
            raise ValueError(
                f"ControllerConfig.average_linearization must be true or false, got {self.average_linearization!r}"
            )
        if not isinstance(self.longitudinal, bool):
            raise ValueError(f"ControllerConfig.longitudinal must be true or false, got {self.longitudinal!r}")
        if not isinstance(self.speed_planning, LongitudinalConfig):
            raise ValueError(
                f"ControllerConfig.speed_planning must be a LongitudinalConfig, got {type(self.speed_planning).__name__}"
            )
        if self.longitudinal and self.sqp_iterations > 1:
            raise ValueError(
                f"ControllerConfig.sqp_iterations = {self.sqp_iterations} is for the steering MPC; the "
                f"longitudinal MPC solves once a step: set sqp_iterations = 1 or longitudinal = false"
            )
        if self.longitudinal and self.preview_multiple is not None and self.preview_multiple > 0:
            raise ValueError(
                f"ControllerConfig.preview_multiple = {self.preview_multiple:g} is for the steering MPC; the "
                f"longitudinal MPC keeps its horizon: set preview_multiple = 0 or longitudinal = false"
            )
        if not self.longitudinal:
            for i, c in enumerate(self.contingencies):
                if c.kind != "friction":
                    raise ValueError(
                        f"ControllerConfig.contingencies[{i}] is a {c.kind} contingency, which needs the "
                        f"longitudinal MPC: set longitudinal = true"
                    )

    def _check_probability(self) -> None:
        p = self.contingency_probability
        if p is None:
            return
        if isinstance(p, (str, bytes)) or not hasattr(p, "__len__"):
            raise ValueError(f"ControllerConfig.contingency_probability must be a sequence of numbers or None, got {p!r}")
        if len(p) != len(self.contingencies):
            raise ValueError(
                f"ControllerConfig.contingency_probability must have one entry per contingency "
                f"({len(self.contingencies)}), got {len(p)}"
            )
        probs = tuple(
            check_real("ControllerConfig", f"contingency_probability[{i}]", v, gt=0, lt=1) for i, v in enumerate(p)
        )
        if len(probs) and not math.fsum(probs) < 1.0:
            raise ValueError(
                f"ControllerConfig.contingency_probability must sum to < 1 (the nominal keeps "
                f"1 - sum), got sum {math.fsum(probs):.6g}"
            )
        object.__setattr__(self, "contingency_probability", probs)

    def with_preview(self, speed: float) -> "ControllerConfig":
        """This configuration with the horizon the rule of ``preview_multiple`` asks at ``speed``.

        The rule: the horizon's distance ``V T`` covers ``k V^2 / (mu g)`` (``k =``
        :attr:`horizon_rule_multiple`; ``V^2 / (mu g)`` is the smallest radius the lowest friction ``mu`` of
        any trajectory holds at ``V``), so ``T >= k V / (mu g)``. Stages with the length and hold
        of the horizon's last are appended (never removed) until it does; ``k = 0`` or a horizon
        long enough returns ``self``.

        Parameters
        ----------
        speed : float
            The top speed the controller will drive at [m/s], > 0.

        Raises
        ------
        ValueError
            If ``speed`` is not a finite number > 0, or the rule would make the horizon longer than
            :data:`MAX_RULE_STAGES` stages.
        """
        v = check_real("ControllerConfig.with_preview", "speed", speed, gt=0, unit="m/s")
        k = self.horizon_rule_multiple
        if k == 0.0:
            return self
        mu = min((self.nominal_mu,) + tuple(c.mu for c in self.contingencies))
        h = self.horizon
        missing = k * v / (mu * GRAVITY) - h.length
        extra = max(0, math.ceil(missing / h.dts[-1] - 1e-9))
        if extra == 0:
            return self
        if len(h.dts) + extra > MAX_RULE_STAGES:
            raise ValueError(
                f"the horizon rule (preview_multiple {k:g}) at {v:g} m/s and mu {mu:g} needs "
                f"{len(h.dts) + extra} stages of {h.dts[-1]:g} s, more than {MAX_RULE_STAGES}: lower the "
                f"speed or preview_multiple, or raise the lowest friction")
        return replace(self, horizon=Horizon(h.dts + (h.dts[-1],) * extra, h.holds + (h.holds[-1],) * extra))

    def with_preview_along(self, speed, length: float) -> "ControllerConfig":
        """:meth:`with_preview` at the top speed of a speed profile over a path of ``length``
        metres (sampled at 1001 points, floored at ``SLIP_MIN_SPEED``); ``self`` where the rule
        is off.

        Parameters
        ----------
        speed : SpeedProfile
            Its ``ux_des(s)`` [m/s].
        length : float
            The path's length [m].

        Raises
        ------
        ValueError
            As :meth:`with_preview`.
        """
        if self.horizon_rule_multiple == 0.0:
            return self
        top = float(np.max(speed.ux_des(np.linspace(0.0, length, 1001))))
        return self.with_preview(max(top, SLIP_MIN_SPEED))

    @property
    def horizon_rule_multiple(self) -> float:
        """The horizon rule's ``k`` in force: ``preview_multiple``, or where it is None the default,
        :data:`DEFAULT_PREVIEW_MULTIPLE` for the steering MPC and 0 for the longitudinal one."""
        if self.preview_multiple is not None:
            return float(self.preview_multiple)
        return 0.0 if self.longitudinal else DEFAULT_PREVIEW_MULTIPLE

    @property
    def trajectory_weights(self) -> tuple[float, ...] | None:
        """Cost weight of each trajectory, nominal first: ``(1 - sum P, P_1, ..., P_K)``.

        None when no probabilities are given (the paper's unweighted sum).
        """
        p = self.contingency_probability
        if p is None:
            return None
        return (1.0 - math.fsum(p),) + tuple(p)

    @property
    def kind(self) -> str:
        """``"dmpc"`` without contingencies, else ``"cmpc"``."""
        return "cmpc" if self.contingencies else "dmpc"
