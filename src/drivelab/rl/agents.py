"""The agents by name, and one hyper-parameter dataclass per algorithm (a docstring per field)."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from typing import Any

from drivelab.envs.lane_follow import lane_follow_reward
from drivelab.errors import ConfigError, UnknownNameError


@dataclass(frozen=True)
class QLearningConfig:
    """Tabular Q-learning (§5.1) on a discretised (d, φ, κ, v) state (κ: the lane's curvature ahead)."""

    alpha: float = 0.2  #: learning rate of the Bellman update Q ← Q + α (target − Q)
    gamma: float = 0.98  #: discount factor λ of the paper's Bellman equation
    eps_start: float = 1.0  #: ε of ε-greedy at step 0
    eps_final: float = 0.05  #: ε after ``eps_fraction`` of the steps (then constant)
    eps_fraction: float = 0.5  #: share of the training steps over which ε decays linearly
    d_edges_m: tuple[float, ...] = (-0.6, -0.3, -0.12, 0.0, 0.12, 0.3, 0.6)  #: bin edges of d (m), left +
    phi_edges_rad: tuple[float, ...] = (-0.2, -0.08, -0.03, 0.0, 0.03, 0.08, 0.2)  #: bin edges of φ (rad)
    v_edges_mps: tuple[float, ...] = (1.5, 3.0)  #: bin edges of v (m/s) (its cruise speeds: 2.2 and 4.5 m/s)
    kappa_edges_inv_m: tuple[float, ...] = (-0.045, -0.025, -0.01, 0.01, 0.025, 0.045)  #: bin edges of κ (1/m, left +); () = no κ


@dataclass(frozen=True)
class DQNConfig:
    """DQN (§5.2, Mnih et al. 2015) as Stable-Baselines3 runs it, with Double DQN as an option."""

    learning_rate: float = 1e-4  #: Adam's step size
    buffer_size: int = 50_000  #: replay capacity in transitions (checked against the memory before allocation)
    learning_starts: int = 1_000  #: env steps of random actions before the first update
    batch_size: int = 32  #: transitions per gradient step
    gamma: float = 0.99  #: discount factor
    train_freq: int = 4  #: env steps (per env) between updates
    gradient_steps: int = 1  #: gradient steps per update
    target_update_interval: int = 1_000  #: K: env steps between copies θ⁻ ← θ of the target network
    exploration_fraction: float = 0.3  #: share of the run over which ε decays linearly
    exploration_initial_eps: float = 1.0  #: ε at step 0
    exploration_final_eps: float = 0.05  #: ε after the decay
    max_grad_norm: float = 10.0  #: gradient clipping (global L2 norm); the loss is Huber's
    double_dqn: bool = True  #: y = r + γ Q(s', argmax_a' Q(s', a'; θ); θ⁻) instead of max_a' Q(s', a'; θ⁻)
    net_arch: tuple[int, ...] = (256,)  #: hidden fully connected layers after the features (then the output layer)


@dataclass(frozen=True)
class SACConfig:
    """SAC (Haarnoja et al. 2018) for the continuous (acc, steer, brake) action — the paper's DDPG comparison."""

    learning_rate: float = 3e-4  #: Adam's step size (actor, critics and temperature)
    buffer_size: int = 100_000  #: replay capacity in transitions
    learning_starts: int = 1_000  #: env steps of random actions before the first update
    batch_size: int = 256  #: transitions per gradient step
    gamma: float = 0.99  #: discount factor
    tau: float = 0.005  #: Polyak factor of the target critics
    train_freq: int = 1  #: env steps (per env) between updates
    gradient_steps: int = 1  #: gradient steps per update
    net_arch: tuple[int, ...] = (256, 256)  #: hidden layers of actor and critics


@dataclass(frozen=True)
class PPOConfig:
    """PPO (Schulman et al. 2017) as Stable-Baselines3 runs it, on vectorised envs: on-policy, so no replay buffer and
    cheap per env step (one batch of updates per rollout), the Roach teacher's algorithm."""

    learning_rate: float = 3e-4  #: Adam's step size
    n_steps: int = 1024  #: env steps per env in a rollout
    batch_size: int = 256  #: transitions per gradient step
    n_epochs: int = 10  #: passes over each rollout
    gamma: float = 0.99  #: discount factor
    gae_lambda: float = 0.95  #: λ of the generalised advantage estimate
    clip_range: float = 0.2  #: the policy ratio's clip
    ent_coef: float = 0.01  #: entropy bonus
    vf_coef: float = 0.5  #: the value loss's weight
    max_grad_norm: float = 0.5  #: gradient clipping (global L2 norm)
    #: train on rewards divided by a running estimate of the return's std (SB3's VecNormalize, rewards only: the
    #: observation is scaled by fixed factors in the network, so nothing of it is needed to drive)
    normalize_reward: bool = True
    net_arch: tuple[int, ...] = (256, 256)  #: hidden layers of the policy and the value networks


@dataclass(frozen=True)
class AgentSpec:
    """An agent: its algorithm, the LaneFollow-v0 observation it sees, its network and defaults."""

    name: str
    algorithm: str  #: "qlearning", "dqn", "sac" or "ppo"
    description: str
    vf: str  #: LaneFollow-v0's visual features (``pretrained`` is ``image`` at the rig's size plus PilotNet's preprocessing)
    extractor: str | None  #: a key of :data:`drivelab.rl.networks.EXTRACTORS`
    hyper: Any  #: QLearningConfig | DQNConfig | SACConfig | PPOConfig
    default_steps: int
    env_overrides: tuple[tuple[str, Any], ...] = field(default_factory=tuple)  #: EnvConfig fields changed for this agent
    image_size: tuple[int, int] = (84, 84)

    def env_kwargs(self) -> dict[str, Any]:
        """The keywords of :func:`drivelab.envs.lane_follow_config` for this agent."""
        vf = "image" if self.vf == "pretrained" else self.vf
        kw: dict[str, Any] = {"vf": vf, **dict(self.env_overrides)}
        if vf == "image":
            kw["image_size"] = (320, 160) if self.vf == "pretrained" else self.image_size
        return kw


#: Q-learning's steering values: finer near 0; 0.1, 0.25, 0.4, 0.6 steer curves of radius 62, 24, 15, 10 m
QLEARN_STEERING = (-0.6, -0.4, -0.25, -0.1, 0.0, 0.1, 0.25, 0.4, 0.6)
#: how far ahead (m) Q-learning reads the lane's curvature κ (about 0.7 s at the 10 mph limit)
QLEARN_CURVATURE_AHEAD_M = (3.0,)
#: Q-learning's cruise speeds: 5 and 10 mph (LaneFollow-v0's speed limit)
QLEARN_SPEEDS_MPS = (2.2352, 4.4704)
#: dqn-pre-cnn's actions: steering × target speed under the cruise control (``CruiseAction``), 9 × 2 = 18.
#: The paper's pedal table cannot hold the 10 mph limit: its lowest non-zero throttle, 0.5, settles at ~25 mph,
#: so a DQN agent on it drove at 24 mph and left the lane in bends. A target speed of 5 or 10 mph keeps every
#: action at or below the limit, and the finer steering near 0 (the steepest bend needs ~0.3) steers without weaving.
DQN_CRUISE = (("action", "cruise"), ("steering_values", QLEARN_STEERING), ("speed_values_mps", QLEARN_SPEEDS_MPS))
#: the DQN agents' on images and sac's ``center`` weight, per half lane width of |d| (LaneFollow-v0's: −0.2). At −0.2,
#: 0.5 m off center costs 0.05 a step against 0.33 of progress at 10 mph, and dqn-pre-cnn settled there or further out:
#: seed 0 drove 1/20 held-out laps (RMSE 0.61 m) after 20k steps. At −1.0 the same 0.5 m costs 0.27: dqn-pre-cnn 20/20
#: for seeds 0–2 (RMSE 0.07–0.13 m), dqn-cnn 20/20 at 10k steps for seeds 0–2 (16/20 at 50k with −0.2), dqn-flatten
#: RMSE 0.44 → 0.05 m; sac's from 0.27 m (25k steps, −0.2) to 0.13 m (30k) and 0.086 m (50k) (docs/rl.md).
CENTER_WEIGHT_STRONG = -1.0
#: dqn-avoid's training episodes: a scenario drawn per episode ("none": plain lane following). Not road_blocked:
#: its route ends before the blocked road, so an agent would never be asked to stop there (the expert's job)
AVOID_SCENARIOS = ("none", "lane_box", "lane_cones", "stopped_car", "lane_blocked", "shoulder", "slow_vehicle")
#: (ahead, behind) m around an obstacle in the lane where the center term is off and leaving the lane ends nothing.
#: Ahead: the obstacle observation's whole range (40 m) — with 30 m, an agent that began to swerve on first sight
#: of an obstacle was ended "off_lane" before the zone began (most episodes after 60k steps of a 100k run). Behind:
#: 20 m is ~4.5 s at 10 mph, inside the 5 s the AGV metric allows to be back within 0.3 m of the lane center
AVOID_PASSING_ZONE_M = (40.0, 20.0)
#: the ``clearance`` term's weight: fully inside an obstacle's 0.5 m clearance costs 1.5x what progress pays at 10 mph,
#: a dense signal long before the collision's one-off −20
AVOID_CLEARANCE_WEIGHT = -0.5

#: ppo-teacher's steering values (finer near 0: a pass's plateau and the way back steer gently) ...
TEACHER_STEERING = (-0.6, -0.4, -0.25, -0.15, -0.07, 0.0, 0.07, 0.15, 0.25, 0.4, 0.6)
#: ... and target speeds: standing (a blocked road: stop and wait), 5 and 10 mph (the limit); 11 × 3 = 33 actions
TEACHER_SPEEDS_MPS = (0.0, 2.2352, 4.4704)
#: its training episodes: lane following and every named scenario, road_blocked included (the env ends it once the car
#: has stood before the blocked road: the correct stop)
TEACHER_SCENARIOS = ("none", "lane_box", "lane_cones", "stopped_car", "lane_blocked", "road_blocked", "shoulder", "slow_vehicle")
#: (ahead, behind) m of its passing zone: behind, 12 m (~2.7 s at 10 mph) leaves the rest of the 5 s to be back in the lane
#: under the center term (dqn-avoid's 20 m left 0.5 s)
TEACHER_PASSING_ZONE_M = (40.0, 12.0)
#: a collision or leaving the road costs 100, what ~45 m of progress pays: with −20 (LaneFollow-v0's) a collision near a
#: route's end cost less than the swerve round the obstacle; 45 m is more than any pass gains
TEACHER_CRASH = -100.0

AGENTS: dict[str, AgentSpec] = {
    a.name: a
    for a in (
        AgentSpec(
            "qlearning",
            "qlearning",
            "tabular Q-learning on discretised (d, φ, κ ahead, v); 9 steering × 2 cruise speeds (5, 10 mph)",
            "waypoints",
            None,
            QLearningConfig(),
            150_000,
            (
                ("waypoints", 0),
                ("curvature_ahead_m", QLEARN_CURVATURE_AHEAD_M),
                ("action", "cruise"),
                ("steering_values", QLEARN_STEERING),
                ("speed_values_mps", QLEARN_SPEEDS_MPS),
            ),
        ),
        AgentSpec(
            "dqn-waypoints",
            "dqn",
            "DQN on 10 lane-center waypoints + (v, d, φ)",
            "waypoints",
            "vector",
            DQNConfig(net_arch=(256, 256), learning_rate=5e-4, buffer_size=100_000, exploration_fraction=0.2),
            100_000,
        ),
        AgentSpec(
            "dqn-flatten",
            "dqn",
            "DQN on the center image as 11×11 gray values + (v, d, φ) (the paper's DQN)",
            "flatten",
            "vector",
            DQNConfig(net_arch=(256, 256)),
            100_000,  # with center −1.0: 20/20 held-out laps at 100k, RMSE 0.049 m (−0.2: 20/20, 0.442 m)
            (("reward", replace(lane_follow_reward(), center=CENTER_WEIGHT_STRONG)),),
        ),
        AgentSpec(
            "dqn-cnn",
            "dqn",
            "DQN-CNN: the paper's 3-conv network on the 64×64 center image + (v, d, φ); 9 steering × 2 cruise speeds (5, 10 mph)",
            "image",
            "paper_cnn",
            # 64×64 instead of 84×84: a gradient step costs 38 ms instead of 53 ms (quiet; 45 vs 110 ms on a busy
            # core; benchmarks/cnn_step_cost.py), and the road ahead is still ~40 px wide. lr 2.5e-4 and ε over 20 %
            # of a 60k run (to 0.05 at 12k): the settings it learned with. With the center weight −1.0 it drove 20/20
            # held-out laps at 10k steps for seeds 0, 1, 2 (RMSE 0.15–0.20 m; seed 0 and 1 at 20k: 0.08, 0.10 m);
            # with −0.2, 16/20 at 50k (docs/rl.md).
            DQNConfig(buffer_size=100_000, learning_starts=2_000, learning_rate=2.5e-4, exploration_fraction=0.2),
            60_000,
            (*DQN_CRUISE, ("reward", replace(lane_follow_reward(), center=CENTER_WEIGHT_STRONG))),
            image_size=(64, 64),
        ),
        AgentSpec(
            "dqn-pre-cnn",
            "dqn",
            "DQN on a cloned PilotNet's conv trunk (frozen; --pretrained MODEL_DIR) + (v, d, φ); 9 steering × 2 cruise speeds (5, 10 mph)",
            "pretrained",
            "pilotnet",
            DQNConfig(buffer_size=20_000, learning_starts=1_000, exploration_fraction=0.2),
            20_000,
            (*DQN_CRUISE, ("reward", replace(lane_follow_reward(), center=CENTER_WEIGHT_STRONG))),
        ),
        AgentSpec(
            "dqn-avoid",
            "dqn",
            "DQN on waypoints + the 4 nearest obstacles (ground truth) + (v, d, φ), trained on obstacle scenarios: pass and come back",
            "waypoints",
            "vector",
            DQNConfig(net_arch=(256, 256), learning_rate=5e-4, buffer_size=100_000, exploration_fraction=0.2),
            100_000,
            (
                *DQN_CRUISE,
                ("scenarios", AVOID_SCENARIOS),
                ("obstacles_ahead", 4),
                ("passing_zone_m", AVOID_PASSING_ZONE_M),
                ("reward", replace(lane_follow_reward(), clearance=AVOID_CLEARANCE_WEIGHT)),
            ),
        ),
        AgentSpec(
            "ppo-teacher",
            "ppo",
            "the privileged teacher: PPO on waypoints + the 4 nearest obstacles (ground truth) + (v, d, φ), every scenario "
            "(road_blocked too); 11 steering × 3 target speeds (0, 5, 10 mph)",
            "waypoints",
            "vector",
            PPOConfig(),
            1_000_000,
            (
                ("action", "cruise"),
                ("steering_values", TEACHER_STEERING),
                ("speed_values_mps", TEACHER_SPEEDS_MPS),
                ("scenarios", TEACHER_SCENARIOS),
                ("obstacles_ahead", 4),
                ("passing_zone_m", TEACHER_PASSING_ZONE_M),
                ("reward", replace(lane_follow_reward(), center=-0.5, clearance=AVOID_CLEARANCE_WEIGHT, crash=TEACHER_CRASH)),
            ),
        ),
        AgentSpec(
            "sac",
            "sac",
            "SAC, continuous (acc, steer, brake), on waypoints + (v, d, φ)",
            "waypoints",
            "vector",
            SACConfig(),
            50_000,  # 20/20 held-out laps, RMSE 0.086 m at 50k (validation RMSE 0.39, 0.16, 0.15, 0.11, 0.096 m at 10k…50k)
            (("action", "continuous"), ("reward", replace(lane_follow_reward(), center=CENTER_WEIGHT_STRONG))),
        ),
    )
}


def agent_spec(name: str) -> AgentSpec:
    if name not in AGENTS:
        raise UnknownNameError("agent", name, sorted(AGENTS))
    return AGENTS[name]


def check_positive_int(what: str, value: object) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise ConfigError(f"{what} must be an integer >= 1, got {value!r}")
    return value


#: hyper-parameters that are a probability: ε at the start or the end of its decay
_PROBABILITIES = frozenset({"eps_start", "eps_final", "exploration_initial_eps", "exploration_final_eps"})
#: hyper-parameters in (0, 1]: discounts, Polyak's factor, the share of the run over which ε decays
_UNIT_FRACTIONS = frozenset({"gamma", "tau", "eps_fraction", "exploration_fraction"})
#: integer hyper-parameters that may be 0 (all others are >= 1)
_COUNTS_FROM_ZERO = frozenset({"learning_starts"})


def tunable_fields(hyper: Any) -> tuple[str, ...]:
    """The hyper-parameters a run may override (``--hyper``, a sweep's ``--grid``): the scalar fields of its dataclass
    (not the network's layers or the state grid's bin edges, which change the model's shape)."""
    return tuple(f.name for f in dataclasses.fields(hyper) if isinstance(getattr(hyper, f.name), (bool, int, float)))


def hyper_value(spec: AgentSpec, key: str, value: object, what: str = "--hyper") -> bool | int | float:
    """``value`` (a number, or its text as the command line gives it) for the hyper-parameter ``key`` of the agent,
    converted to the field's type and checked; ``what`` names the option in the errors."""
    h = spec.hyper
    valid = tunable_fields(h)
    if key not in valid:
        raise ConfigError(f"{what} {key!r}: not a hyper-parameter of {spec.name} ({type(h).__name__}); valid: {', '.join(valid)}")
    default = getattr(h, key)
    bad = ConfigError(f"{what} {key}={value!r} for {spec.name}: expected {_expected(key, default)}")
    if isinstance(default, bool):
        if isinstance(value, str) and value.lower() in ("true", "false", "1", "0"):
            return value.lower() in ("true", "1")
        if isinstance(value, bool):
            return value
        raise bad
    if isinstance(value, bool):
        raise bad
    try:
        number = float(value) if isinstance(value, (str, int, float)) else math.nan
    except ValueError:
        raise bad from None
    if not math.isfinite(number):
        raise bad
    if isinstance(default, int):
        if number != int(number) or number < (0 if key in _COUNTS_FROM_ZERO else 1):
            raise bad
        return int(number)
    ok = 0 <= number <= 1 if key in _PROBABILITIES else 0 < number <= 1 if key in _UNIT_FRACTIONS else number > 0
    if not ok:
        raise bad
    return number


def _expected(key: str, default: object) -> str:
    if isinstance(default, bool):
        return "true or false"
    if isinstance(default, int):
        return f"an integer >= {0 if key in _COUNTS_FROM_ZERO else 1}"
    if key in _PROBABILITIES:
        return "a number in [0, 1]"
    return "a number in (0, 1]" if key in _UNIT_FRACTIONS else "a number > 0"


def hyper_with(spec: AgentSpec, overrides: Sequence[tuple[str, object]], what: str = "--hyper") -> Any:
    """The agent's hyper-parameter dataclass with ``overrides`` ((field, value) pairs, each checked by
    :func:`hyper_value`) applied; a field given twice is refused."""
    keys = [k for k, _ in overrides]
    twice = sorted({k for k in keys if keys.count(k) > 1})
    if twice:
        raise ConfigError(f"{what}: {', '.join(twice)} given more than once")
    return replace(spec.hyper, **{k: hyper_value(spec, k, v, what) for k, v in overrides})
