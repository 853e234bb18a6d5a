"""Settings of the planning pipeline (:class:`PipelineConfig`) and the request defaults."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

from urplanner_core.planning.shortcut import ShortcutConfig
from urplanner_core.planning.terminal import TerminalConfig
from urplanner_core.planning.timing import TimingConfig

#: The optional stages of the chain (``PipelineConfig.stages``), in the order
#: :func:`~urplanner_core.planning.chain.default_chain` runs them: the candidate sources
#: after the direct rollouts, then the terminal stage's options.
STAGES: tuple[str, ...] = (
    "servo",
    "demos",
    "proxy",
    "nominal",
    "via",
    "home",
    "retreat",
    "escape",
    "unwind",
)

#: The :class:`PipelineConfig` fields a request's zero fields resolve to and the bounds it
#: is checked against; :meth:`PlanningPipeline.set_request_defaults` may change them.
REQUEST_DEFAULTS = (
    "velocity_scaling",
    "acceleration_scaling",
    "timeout",
    "position_tolerance",
    "orientation_tolerance",
    "min_position_tolerance",
    "min_orientation_tolerance",
)


@dataclass(frozen=True)
class PipelineConfig:
    """Settings of :class:`PlanningPipeline` (the ROS parameters build the same dataclass).

    Attributes:
        velocity_scaling: default fraction of the URDF velocity limits (MoveIt's 0.25).
        acceleration_scaling: default fraction of the spec's acceleration limits (0.25).
        min_scaling: smallest scaling a request may ask for; below it a trajectory takes
            more than 100× its full-speed time, which is nearly always a unit mistake.
        timeout: default wall-clock budget of one request (s).
        rollout_order: the first rollouts, ``"actor"`` (μ(s)) and/or ``"ape2"`` (V_HPE
            selection), in the order tried.
        retries: extra seeded APE2 rollouts after the ``rollout_order`` ones fail.
        rollout_stall_steps: the ``rollout_order`` rollouts stop once their state nearest
            the goal is within the terminal stage's capture radius and this many steps have
            not come closer (0: off); the answer is the same path to that state. A policy
            that does not reach the tolerance itself typically comes within 1-3 cm in 30-80
            steps and then circles there until the step cap (200): on Scenario 1, Scenario 2
            and table_pick 62-84 of 100 seen and rotated rollouts ran to the cap; stopping
            30 steps after the nearest state cut them to 72-133 steps on average and moved
            the nearest state of 3-8 of them by at most 3.7 mm. The retries run to the cap:
            their exploration answered a Scenario 1 goal that no stalled rollout did.
        rollout_stall_progress: for the stall stop, a step comes closer only when it lowers
            the best error so far by more than this (m). Scenario 1's policy comes within
            2 cm in ~60 steps and then creeps to ~1.4 cm by the cap, by ~0.05 mm a step;
            30 steps without any improvement (the setting before) let 100 seen rollouts
            run 122 steps on average; 15 steps without 1 mm of progress, 87 (Scenario 2
            67 → 48, table_pick 82 → 61, shelf_cell 47 → 40; the same goals answered on
            the seven scenes, the terminal stage covering the last centimetre).
        seed: seeds the retries (``seed + i``) when the caller passes no generator.
        fallback: use IK + OMPL RRTConnect when every rollout fails.
        fallback_time_limit: RRTConnect's search budget (s), within the request's timeout.
        exact_step: largest joint step (rad) between configurations of the exact check.
        max_joint_step: waypoints are densified to this joint step (rad) before the spline
            of the time parameterization, keeping it near the checked straight lines.
        sample_period: spacing of the trajectory points (s). Each point carries TOPP-RA's
            exact position, velocity and acceleration, which joint_trajectory_controller
            interpolates with splines; 0.05 s keeps the chord between points within ~1.5 mrad
            of the timed spline at the default scaling (~1.5 mm at 1 m; the safety offset is
            5 cm; MoveIt's TOTG resamples at 0.1 s),
            and the exact check verifies the points densified along those chords.
        tcp_step: densification (rad) of the TCP path length.
        grid_per_knot: TOPP-RA grid points per spline segment (2: ~3 % longer trajectories
            than 4 at half the timing cost; the result is scaled into the limits either way).
        corner_span: the spline is densified at ``max_joint_step`` only this far (rad)
            around each waypoint, 4× coarser in the middle of long straight segments
            (:class:`~urplanner_core.planning.timing.TimingConfig`); ``None`` everywhere.
            Shortcut paths are a few long segments: same durations and deviation from the
            checked lines, ~2× less timing cost.
        position_tolerance: default final TCP position tolerance of a request (m); MoveIt's
            default goal tolerance is the same 1 mm.
        orientation_tolerance: default final rotation tolerance of a request (rad).
        min_position_tolerance, min_orientation_tolerance: the tightest a request may ask
            for (m, rad); tighter is INVALID_GOAL_CONSTRAINTS (below the numerical
            resolution the timing and the controller keep).
        terminal: the terminal stage after each rollout (its ``capture_radius`` also sets
            how close a rollout that does not reach must come to be finished by it).
        shortcut: shortcut the learned paths before timing.
        shortcut_config: the shortcut's settings.
        stages: the optional stages that are on (:data:`STAGES`, any order; the chain's
            order is :func:`~urplanner_core.planning.chain.default_chain`'s): ``servo``
            (the terminal stage's servo from the start, for a goal within ``servo_radius``),
            ``demos`` (a checked joint line onto one of the fit's verified demonstrations
            toward a goal near the request's, then the demonstration),
            ``proxy`` (rollouts toward the nearest pose of the space the policy was trained
            for), ``nominal`` (toward the goal's position with the region's nominal
            orientation), ``via`` (two legs through the region's centre), ``home`` (from
            the scene's start configuration), ``retreat`` (after backing the TCP off along
            its tool axis), and the terminal stage's ``escape`` (null-space escapes and
            limit recoveries) and ``unwind`` (the flange joint's unwind). Each stage is a
            module of :mod:`urplanner_core.planning.stages`, described there.
        stage_order: run the stages between the direct rollouts and the fallback in the
            order of the policy's stage evidence where it has one (``POLICIES/<policy>/
            stages.json``, :mod:`~urplanner_core.planning.evidence`: least expected time
            to an answer first; with the fallback on, stages that never answered are
            skipped); off, or without evidence, or for a joint goal: the chain's order.
        servo_radius: the ``servo`` stage tries goals within this distance (m) of the
            start's TCP.
        retreat_distances: the back-off distances tried (m).
        proxy_max_offset: a proxy farther than this from the goal (m) is not tried.
        proxy_first: with the ``proxy`` stage on, the direct rollouts aim at the goal's
            proxy where it has one (a goal outside the space the policy was trained for)
            and the ``proxy`` stage tries the goal itself
            (:mod:`~urplanner_core.planning.stages.rollouts`); off: the direct rollouts
            aim at the goal and the stage at the proxy.
        learned_budget: with the fallback on, the learned stages start no rollout after
            this many seconds of the request (s), so the fallback keeps the rest of the
            timeout (a goal no learned stage reaches still gets RRTConnect's answer); with
            the fallback off they may use the whole timeout.
    """

    velocity_scaling: float = 0.25
    acceleration_scaling: float = 0.25
    min_scaling: float = 0.01
    timeout: float = 5.0
    rollout_order: tuple[str, ...] = ("actor", "ape2")
    retries: int = 3
    rollout_stall_steps: int = 15
    rollout_stall_progress: float = 0.001
    seed: int = 0
    fallback: bool = True
    fallback_time_limit: float = 2.0
    exact_step: float = 0.02
    max_joint_step: float = 0.05
    sample_period: float = 0.05
    tcp_step: float = 0.01
    grid_per_knot: int = 2
    corner_span: float | None = 0.15
    position_tolerance: float = 1e-3
    orientation_tolerance: float = 0.01
    min_position_tolerance: float = 1e-4
    min_orientation_tolerance: float = 1e-3
    terminal: TerminalConfig = field(default_factory=TerminalConfig)
    shortcut: bool = True
    shortcut_config: ShortcutConfig = field(default_factory=ShortcutConfig)
    stages: tuple[str, ...] = STAGES
    stage_order: bool = True
    servo_radius: float = 0.15
    retreat_distances: tuple[float, ...] = (0.05, 0.1)
    proxy_max_offset: float = 0.15
    proxy_first: bool = True
    learned_budget: float = 2.0

    def __post_init__(self) -> None:
        unknown = sorted(set(self.stages) - set(STAGES))
        if unknown:
            raise ValueError(f"PipelineConfig: unknown stages {unknown} (of {', '.join(STAGES)})")
        if self.servo_radius <= 0 or min(self.retreat_distances, default=1.0) <= 0:
            raise ValueError("PipelineConfig: servo_radius > 0 and retreat_distances > 0")
        if self.proxy_max_offset < 0 or self.learned_budget <= 0:
            raise ValueError("PipelineConfig: proxy_max_offset >= 0 and learned_budget > 0")
        if not 0.0 < self.min_scaling <= 1.0:
            raise ValueError("PipelineConfig: min_scaling must be in (0, 1]")
        for label in ("velocity_scaling", "acceleration_scaling"):
            if not self.min_scaling <= getattr(self, label) <= 1.0:
                raise ValueError(f"PipelineConfig: {label} must be in [min_scaling, 1]")
        if self.timeout <= 0 or self.fallback_time_limit <= 0:
            raise ValueError("PipelineConfig: timeout and fallback_time_limit must be > 0")
        if not self.rollout_order or not set(self.rollout_order) <= {"actor", "ape2"}:
            raise ValueError("PipelineConfig: rollout_order must list 'actor' and/or 'ape2'")
        if self.retries < 0 or self.rollout_stall_steps < 0 or self.rollout_stall_progress < 0:
            raise ValueError("PipelineConfig: retries and rollout_stall_steps must be >= 0")
        if min(self.exact_step, self.max_joint_step, self.sample_period, self.tcp_step) <= 0:
            raise ValueError("PipelineConfig: steps and sample_period must be > 0")
        for label in ("position", "orientation"):
            low = getattr(self, f"min_{label}_tolerance")
            if not 0.0 < low <= getattr(self, f"{label}_tolerance"):
                raise ValueError(
                    f"PipelineConfig: 0 < min_{label}_tolerance <= {label}_tolerance needed"
                )

    def on(self, stage: str) -> bool:
        """Whether the optional stage ``stage`` (of :data:`STAGES`) is on."""
        return stage in self.stages

    @property
    def terminal_settings(self) -> TerminalConfig:
        """``terminal`` with the ``escape`` and ``unwind`` stages' switches applied: what
        every terminal stage of a request runs with."""
        cfg = self.terminal
        if not self.on("escape") and (cfg.escape_samples or cfg.limit_recoveries):
            cfg = dataclasses.replace(cfg, escape_samples=0, limit_recoveries=0)
        if not self.on("unwind") and cfg.unwind:
            cfg = dataclasses.replace(cfg, unwind=False)
        return cfg

    @property
    def timing(self) -> TimingConfig:
        """The time parameterization settings these fields imply."""
        return TimingConfig(
            sample_period=self.sample_period,
            densify_step=self.max_joint_step,
            grid_per_knot=self.grid_per_knot,
            corner_span=self.corner_span,
        )


def with_request_defaults(config: PipelineConfig, **values: float) -> PipelineConfig:
    """``config`` with some :data:`REQUEST_DEFAULTS` replaced, validated as
    :class:`PipelineConfig` does (``ValueError`` names what is wrong)."""
    unknown = sorted(set(values) - set(REQUEST_DEFAULTS))
    if unknown:
        raise ValueError(f"set_request_defaults: not a request default: {', '.join(unknown)}")
    return dataclasses.replace(config, **values)
