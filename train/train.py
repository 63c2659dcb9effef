"""Train the simulated Minitaur to walk with minimal human effort: the paper's system, end to end.

The default is the paper's flat-ground experiment (a 5.0x2.0 m workspace, one SafeSAC per task, 2 gradient steps per
control step) with this project's means of keeping a fast gait inside it with nobody's help: four tasks (forward,
backward and the two turns) scheduled by the room along the heading, with its room guards, 2.5 s episodes, and the
halt and scripted walk in by the edge (``TrainConfig``; ``--tasks 2 --episode-s 5`` is the paper's schedule). Each run
writes one folder, ``<out>/<run name>/``, named after its configuration and seed::

    config.json           the configuration (a resumed run reads it back)
    episodes.csv          one row per episode: task, return, speed, how it ended, human-effort counters
    path.csv              the torso's x, y and task every 5 control steps
    eval.csv              deterministic evaluation episodes (with --eval-every)
    logs/<segment>/       SB3's CSV logs (progress.csv per task: lambda, losses, ...), one segment per (re)start
    checkpoint/           the latest checkpoint: models, replay buffers, tables, env and robot state, RNG states
    checkpoint.prev/      the one before, the fallback if the latest is damaged
    final/                the final models
    plots/*.png           learning curves, human effort over training, the path in the workspace

``--resume`` continues a killed run from its latest good checkpoint, replay buffers, counters and the simulated
robot's pose included; it refuses, with a one-line error, where there is no checkpoint to resume from. Ctrl-C stops
a run at its next episode end with a checkpoint and prints the command that continues it (a second Ctrl-C: at once).

Usage::

    python -m train.train [--algo safe_sac] [--tasks 2] [--terrain flat] [--workspace large] [--seed 0]
                          [--steps 60000] [--out runs] [--resume] [--learning {lockstep,async,auto}]

``--learning async`` (the default ``auto`` on ``--backend hardware``) takes the gradient steps in a learner process
while the robot acts (the README's "Asynchronous learning"); lockstep, the sim default, is the reproducible mode.
"""

from __future__ import annotations

import argparse
import ast
import dataclasses
import functools
import glob
import hashlib
import inspect
import json
import os
import pickle
import random
import re
import shlex
import shutil
import signal
import sys
import threading
import time
import typing
import zipfile
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any

import gymnasium as gym
import numpy as np
import pandas as pd
import torch as th
import tyro
import yaml
from stable_baselines3 import PPO, SAC, TD3
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.logger import configure

import minitaur_env  # noqa: F401  (registers MinitaurReal-v0)
from minitaur_env import _validation
from minitaur_env.backends.hardware import Operator, terminal_operator
from minitaur_env.env import EDGE_STRIP_M, MinitaurRealEnv, make_room_scheduler
from minitaur_env.hardware.protocol import LinkKeyError, load_key, load_pose_key
from minitaur_env.robot import CONTROL_PERIOD_S
from minitaur_env.scheduler import SCHEDULERS, task_set
from minitaur_env.terrain import TERRAINS
from minitaur_env.workspace import WORKSPACE_PRESETS, Workspace
from sb3_safe import HumanEffortCallback, MultiTaskSafeSAC, SafeSAC, SafetyPenaltyWrapper
from sb3_safe.common.callbacks import EPISODE_COLUMNS, PATH_COLUMNS, ControlTimingCallback
from sb3_safe.common.io import fsync_dir, fsync_tree, write_atomic
from sb3_safe.common.threads import set_threads
from sb3_safe.safe_sac.policies import SAFETY_CRITICS
from sb3_safe.safe_sac.safe_sac import LAMBDA_ESTIMATES

ALGOS: dict[str, type[BaseAlgorithm]] = {"safe_sac": SafeSAC, "sac": SAC, "td3": TD3, "ppo": PPO}
OFF_POLICY = ("safe_sac", "sac", "td3")
#: SafeSAC's own defaults, which the run's SafeSAC settings start from (one place for each).
SAFE_SAC_DEFAULTS = {name: parameter.default for name, parameter in inspect.signature(SafeSAC.__init__).parameters.items()}
#: SafeSAC's settings that a run chooses (the CLI's ``--lambda-estimate`` and the others).
LAMBDA_SETTINGS = ("lambda_estimate", "lambda_learning_rate", "violation_tolerance")
#: What a run ran with for the settings that ``config.json`` gained later: a saved configuration without one
#: resumes with this, whatever today's default is.
SETTINGS_BEFORE_THEIR_FLAGS = {
    "lambda_estimate": "replay",
    "lambda_learning_rate": 3e-4,
    "violation_tolerance": None,
    "scheduler": "paper",
    "safety_critic": "separate",
    "safety_net_arch": None,
    "learning": "lockstep",
    "edge_halt_s": 0.0,
    "edge_tolerance_m": 0.0,
    "band_tolerance_m": 0.0,
    "edge_walk_in_s": 0.0,
    "edge_walk_in_m": 0.05,
    "edge_walk_in_widens": False,
    "room_guards": False,
    "competent_turns_only": False,
    "veer_margin": 0.1,
}
#: The room scheduler's knobs that ``room_guards`` sets besides the run's ``veer_margin`` (``RoomScheduler``'s; the
#: README's Autonomy section says what each guards against; both: :attr:`TrainConfig.room_guards_kwargs`).
#: ``--env-kwargs room_scheduler_kwargs "{...}"`` overrides them key by key.
ROOM_GUARDS = dict(practice_until_yaw_rate=0.3, reach_margin=1.3, turns_to_fit=2, room_limited_walks=True)
#: The room scheduler's knobs that are settings of the run's own (``--env-kwargs room_scheduler_kwargs`` may not give
#: them; a saved configuration that gave one there resumes with it as that setting).
OWN_ROOM_SCHEDULER_KEYWORDS = {"competent_turns_only": "--competent-turns-only / --no-competent-turns-only"}
#: The env's keywords that a run gave through ``--env-kwargs`` before they became settings of the run's own (a saved
#: configuration with one resumes with it as that setting).
ENV_KWARGS_NOW_SETTINGS = ("edge_walk_in_m", "band_tolerance_m")
#: ``--learning``: lockstep, async, or auto (async on the hardware backend, lockstep in sim).
LEARNING_CHOICES = ("lockstep", "async", "auto")
EVAL_COLUMNS = ["timestep", "task", "task_timesteps", "steps", "fell", "speed_m_s", "yaw_rate_rad_s", "drift_m"]
#: The checkpoint folders of a run: the latest, one being written, the one before.
LATEST, NEW, PREVIOUS = "checkpoint", "checkpoint.new", "checkpoint.prev"
#: What a run folder may hold besides ``config.json``: a folder with any of these and no configuration is not a
#: run this script wrote, and is never written over.
RUN_FILES = ("episodes.csv", "path.csv", "eval.csv", LATEST, NEW, PREVIOUS, "final", "logs", "plots")


class CheckpointError(RuntimeError):
    """A checkpoint that cannot be resumed from, or a run with none that can. The message is one line naming what
    is wrong; ``folder`` is the damaged checkpoint, where there is one."""

    def __init__(self, message: str, folder: Path | None = None) -> None:
        super().__init__(message)
        self.folder = folder


#: Settings that do not name a run's folder: how long it runs (a resumed run may run longer), its threads (a sweep
#: gives them), how often it checkpoints and evaluates, and how it reaches a robot.
NOT_IN_RUN_NAME = (
    "steps",
    "threads",
    "checkpoint_every",
    "eval_every",
    "robot_address",
    "pose_address",
    "key_file",
    "pose_key_file",
)


def _jsonable(value: Any) -> Any:
    return list(value) if isinstance(value, tuple) else value


#: The values of ``--env-kwargs`` and ``--algo-kwargs``: the CLI gives strings, read as Python literals
#: (:func:`_literal_values`); a saved configuration gives the values.
KeywordValue = str | int | float | bool | None
#: The keywords of ``gym.make("MinitaurReal-v0", ...)``.
ENV_KEYWORDS = frozenset(inspect.signature(MinitaurRealEnv.__init__).parameters) - {"self"}


@functools.cache  # (a TrainConfig is made and replaced often; the signatures do not change)
def _learner_keywords(algo: str) -> frozenset[str]:
    """The keywords of one learner of ``algo``'s (its constructor's and, through ``**kwargs``, its parents')."""
    names: set[str] = set()
    for cls in ALGOS.get(algo, SafeSAC).__mro__:
        if "__init__" in vars(cls):
            names |= set(inspect.signature(cls.__init__).parameters)
    return frozenset(names - {"self", "args", "kwargs", "policy", "env", "_init_setup_model"})


#: The env's keywords that a run's own settings give (``--env-kwargs`` may not: one place for each).
OWN_ENV_KEYWORDS = {
    "backend": "--backend",
    "backend_options": "--robot-address, --pose-address, --key-file, --pose-key-file",
    "terrain": "--terrain",
    "workspace": "--workspace",
    "tasks": "--tasks",
    "scheduler": "--scheduler",
    "task": "--tasks",
    "reward_scale": "--reward-scale",
    "drift_weight": "--drift-weight",
    "boundary_margin": "--boundary-margin",
    "boundary_stopping_s": "--boundary-stopping-s",
    "edge_halt_s": "--edge-halt-s",
    "edge_tolerance_m": "--edge-tolerance-m",
    "band_tolerance_m": "--band-tolerance-m",
    "edge_walk_in_s": "--edge-walk-in-s",
    "edge_walk_in_m": "--edge-walk-in-m",
    "edge_walk_in_widens": "--edge-walk-in-widens",
    "episode_duration_s": "--episode-s",
}
#: The learners' keywords that a run's own settings give (``--algo-kwargs`` may not).
OWN_ALGO_KEYWORDS = {
    "learning_starts": "--learning-starts",
    "batch_size": "--batch-size",
    "gradient_steps": "--gradient-steps",
    "n_steps": "--rollout-steps",
    "seed": "--seed",
    "lambda_estimate": "--lambda-estimate",
    "lambda_learning_rate": "--lambda-learning-rate",
    "violation_tolerance": "--violation-tolerance",
    "learning": "--learning",
    "async_options": "--learning, --unthrottled",
    "verbose": "(the multi-task learner's own)",
}


def _literal_values(name: str, values: dict[str, Any], known: frozenset[str], own: dict[str, str]) -> dict[str, Any]:
    """``values`` with each string read as a Python literal where it is one (``"1e-4"``, ``"None"``, ``"(64, 64)"``;
    ``"flat"`` stays a string): the CLI gives strings, a saved configuration the values.

    :raises ValueError: for a name that is not one of ``known``, or that a setting of the run's own gives (``own``)
    """
    if not isinstance(values, dict):
        raise ValueError(f"{name} must be a dict of keyword arguments, got {values!r}")
    unknown = sorted(set(values) - known)
    if unknown:
        raise ValueError(f"{name}: unknown keyword(s) {unknown}; known: {sorted(known)}")
    for key in values:
        if key in own:
            raise ValueError(f"{name}: {key!r} is a setting of the run's own: give it with {own[key]}")
    parsed = {}
    for key, value in values.items():
        if isinstance(value, str):
            try:
                value = ast.literal_eval(value)
            except (ValueError, SyntaxError):
                pass  # a plain string
        parsed[key] = list(value) if isinstance(value, tuple) else value  # as config.json will hold it
    return parsed


@functools.cache
def _float_settings() -> tuple[str, ...]:
    """The :class:`TrainConfig` settings that are real numbers (or ``None``)."""
    return tuple(name for name, hint in typing.get_type_hints(TrainConfig).items() if hint in (float, float | None))


def _default(field: dataclasses.Field) -> Any:
    return field.default_factory() if field.default is dataclasses.MISSING else field.default


@dataclass
class TrainConfig:
    """One training run. ``tasks=1`` is the paper's single-task baseline: one forward policy, no scheduler.

    ``reward_scale``, ``drift_weight``, ``boundary_stopping_s``, ``edge_halt_s``, ``edge_tolerance_m``,
    ``band_tolerance_m``, ``edge_walk_in_s``, ``edge_walk_in_m``, ``tasks``, ``scheduler``, ``room_guards`` and
    ``episode_s`` are this
    project's defaults, not the paper's (see the README): at reward scale 1
    a step's reward (a few mm) is lost beside SAC's entropy bonus; the drift cost and the band that widens with the
    outward speed keep a fast robot from leaving the workspace by a long side; the halt after a stop by the edge
    (``0``: none, the paper's) and the edge strip's tolerance (``0``: any outward motion stops, as in the rest of
    the band) keep a robot from creeping out through a string of one-step episodes; the four tasks with the room
    scheduler (``scheduler=None``: the room scheduler for four tasks, the paper's for two) and 2.5 s episodes keep a
    fast gait that veers from trapping itself against the long sides, as two tasks did (``--tasks 2 --episode-s 5``
    is the paper's set-up). The walk in after a halt (``edge_walk_in_s``, to ``edge_walk_in_m`` past the band's margin)
    gives a gait that cannot walk yet a way back in, the band's tolerance (``band_tolerance_m``; ``0``: any outward
    motion stops, the paper's) lets a slow walk heading back in out of the band through its sway, and the room guards
    (:data:`ROOM_GUARDS`) keep a fast gait's walks, which scatter and veer, and its turns, which travel, from ending
    in the band.

    ``key_file`` (hardware) names the file of the link's shared key; ``None``: ``$MINITAUR_LINK_KEY_FILE`` or
    ``$MINITAUR_LINK_KEY`` (the README's hardware section). ``pose_key_file``, the motion capture's own key;
    ``None``: ``$MINITAUR_POSE_KEY_FILE``, else the link's key. The keys themselves are never stored in
    ``config.json``.

    ``safety_critic`` and ``safety_net_arch`` are SafeSAC's policy options (:class:`~sb3_safe.safe_sac.SafeSACPolicy`):
    ``"separate"`` safety networks (``safety_net_arch``: their hidden layers; ``None``: ``net_arch``), a
    ``"head"`` on the reward critics' networks, or a ``"readout"`` (that head, its loss training only its own weights).

    ``learning`` is ``"lockstep"`` (every control step waits for ``gradient_steps`` gradient steps: reproducible, the
    sim default), ``"async"`` (a learner process trains while the robot acts with the latest published weights, at
    most ``gradient_steps`` updates per control step; resumable, not reproducible) or ``"auto"`` (the default: async
    on the hardware backend, lockstep in sim); :attr:`learning_mode` is the one the run uses. A configuration saved
    before the option resumes as lockstep. Asynchronous learning takes at most ``gradient_steps`` updates per control
    step, and in sim the actor waits for them; ``unthrottled`` lets the learner take as many as it can while the
    actor goes on.
    """

    algo: str = "safe_sac"
    """safe_sac, or a stock SB3 baseline: sac, td3, ppo"""
    safety_weight: float = 0.0
    """the baselines' fixed w of the reward r + w f_s"""
    lambda_estimate: str = SAFE_SAC_DEFAULTS["lambda_estimate"]
    """what SafeSAC's lambda reads as the current policy's safety: critic, recent or replay (README)"""
    lambda_learning_rate: float = SAFE_SAC_DEFAULTS["lambda_learning_rate"]
    """SafeSAC's step of lambda"""
    violation_tolerance: float | None = SAFE_SAC_DEFAULTS["violation_tolerance"]
    """SafeSAC's chance constraint P(f_s < 0) <= this share; None: the expectation E[f_s] >= 0 (README)"""
    safety_critic: str = "separate"
    """SafeSAC's safety critic: separate networks, a head on the reward critics' (about SAC's cost), or a readout (a
    head whose loss trains only its own weights)"""
    safety_net_arch: tuple[int, ...] | None = None
    """hidden layers of SafeSAC's separate safety networks (None: --net-arch)"""
    tasks: int = 4
    """1 (the single-task forward baseline), 2 (forward, backward) or 4 (and the turns)"""
    scheduler: str | None = None
    """paper or room: the task scheduler; None: room with 4 tasks, paper with 2"""
    room_guards: bool = True
    """with the room scheduler: its guards against a fast, veering gait walking into the band (README: Autonomy);
    False: its own defaults"""
    veer_margin: float = 0.1
    """with the room guards: how much more (rad/s) than a walk's running yaw rate, either way, its arcs may veer and
    still have to stay clear of the band (the scheduler's veer_margin; a run saved before the option resumes with
    0.1)"""
    competent_turns_only: bool = False
    """with the room scheduler: once a turn turns, only a turn that turns is sent where no walk fits (the scheduler's
    competent_turns_only; a run saved before the option resumes without it)"""
    terrain: str = "flat"
    """flat, mattress or doormat"""
    workspace: str = "large"
    """small, medium or large"""
    seed: int = 0
    steps: int = 60_000
    """control steps in all (all tasks together); on resume, without it, the run's"""
    reward_scale: float = 20.0
    drift_weight: float = 1.0
    """cost per m of sideways drift"""
    boundary_margin: float = 0.2
    """the boundary band, m"""
    boundary_stopping_s: float = 0.3
    """the band's widening: s of outward speed"""
    edge_halt_s: float = 1.0
    """after a stop by the band within 0.1 m of the edge, hold the robot until at rest, at most this long (s); 0: walk
    on (the paper)"""
    edge_tolerance_m: float = 0.01
    """within 0.1 m of the edge, stop an episode once the robot is this much further out than where it began (m); 0: at
    any outward motion, as in the rest of the band"""
    band_tolerance_m: float = 0.005
    """in the rest of the band, stop a walk heading clearly back in once the robot is this much further out than where
    it began (m, less than --boundary-margin); 0: at any outward motion (the paper); a walk along an edge or out always"""
    edge_walk_in_s: float = 4.0
    """after a halt by the edge, trot the robot back in (scripted) for at most this long (s); 0: the paper's robot has
    no way in but its learned gaits"""
    edge_walk_in_m: float = 0.05
    """how far past the band's margin (m) that trot takes the robot (0.3 with 6 s: candidate 4 of the README's Autonomy
    section)"""
    edge_walk_in_widens: bool = False
    """that trot goes --edge-walk-in-m past the band as wide as the speed the robot was stopped at makes it
    (--boundary-stopping-s), not past the fixed margin"""
    episode_s: float = 2.5
    """the episode's time limit (s): the env's episode_duration_s"""
    gradient_steps: int = 2
    """per control step"""
    learning: str = "auto"
    """lockstep: each control step waits for its gradient steps (reproducible); async: a learner process trains while
    the robot acts (README); auto: async on --backend hardware, lockstep in sim"""
    unthrottled: bool = False
    """async: the learner takes as many gradient steps as it can while the robot acts, not --gradient-steps per control
    step (which the sim robot waits for)"""
    learning_starts: int = 1000
    """random steps per learner first"""
    batch_size: int = 256
    net_arch: tuple[int, ...] = (256, 256)
    """hidden layer sizes"""
    rollout_steps: int = 2048
    """PPO's n_steps"""
    checkpoint_every: int = 5000
    """control steps"""
    eval_every: int = 0
    """control steps; 0: no evaluation"""
    threads: int = 1
    """torch and BLAS threads of the run (README: Threads)"""
    backend: str = "sim"
    """sim, or hardware: the real robot (README)"""
    robot_address: str = "127.0.0.1:9870"
    """host:port of the robot (hardware)"""
    pose_address: str = "127.0.0.1:9871"
    """host:port of the motion-capture source (hardware)"""
    key_file: str | None = None
    """the link's key (hardware); None: $MINITAUR_LINK_KEY_FILE or $MINITAUR_LINK_KEY"""
    pose_key_file: str | None = None
    """the motion capture's own key (hardware); None: $MINITAUR_POSE_KEY_FILE, else the link's key"""
    env_kwargs_extra: Annotated[dict[str, KeywordValue], tyro.conf.arg(name="env-kwargs")] = dataclasses.field(
        default_factory=dict
    )
    """more keywords of gym.make("MinitaurReal-v0", ...), over the run's own: NAME VALUE ... (Python literals)"""
    algo_kwargs: dict[str, KeywordValue] = dataclasses.field(default_factory=dict)
    """more keywords of each learner (SAC's learning_rate, gamma, tau, ent_coef, buffer_size, ...; PPO's), over the
    run's own: NAME VALUE ... (Python literals)"""

    def __post_init__(self) -> None:
        for name in _float_settings():  # 25 from a YAML file is the flag's 25.0: one run, one folder name
            value = getattr(self, name)
            if isinstance(value, (int, np.integer)) and not isinstance(value, bool):
                setattr(self, name, float(value))
        self.env_kwargs_extra = _literal_values("env_kwargs", self.env_kwargs_extra, ENV_KEYWORDS, OWN_ENV_KEYWORDS)
        own = {name: flag for name, flag in OWN_ALGO_KEYWORDS.items() if not (self.algo == "ppo" and name == "batch_size")}
        self.algo_kwargs = _literal_values("algo_kwargs", self.algo_kwargs, _learner_keywords(self.algo), own)
        self.net_arch = tuple(self.net_arch)
        if self.safety_net_arch is not None:
            self.safety_net_arch = tuple(self.safety_net_arch)  # config.json holds a list
        if self.algo not in ALGOS:
            raise ValueError(f"unknown algo {self.algo!r}; choose one of {sorted(ALGOS)}")
        if self.tasks not in (1, 2, 4):
            raise ValueError(f"tasks must be 1 (single-task baseline), 2 or 4, got {self.tasks!r}")
        if self.algo == "ppo" and self.tasks != 1:
            raise ValueError(
                f"algo 'ppo' is on-policy and its rollouts cannot be split episode by episode between tasks: "
                f"use it with tasks=1, got tasks={self.tasks!r}"
            )
        if self.algo == "safe_sac" and self.safety_weight != 0:
            raise ValueError(f"safety_weight is for the stock baselines; SafeSAC learns its own, got {self.safety_weight!r}")
        if self.lambda_estimate not in LAMBDA_ESTIMATES:
            raise ValueError(f"lambda_estimate must be one of {LAMBDA_ESTIMATES}, got {self.lambda_estimate!r}")
        if not (np.isfinite(self.lambda_learning_rate) and self.lambda_learning_rate > 0):
            raise ValueError(f"lambda_learning_rate must be positive, got {self.lambda_learning_rate!r}")
        if self.violation_tolerance is not None and not 0 <= self.violation_tolerance < 1:
            raise ValueError(f"violation_tolerance must be None or a share in [0, 1), got {self.violation_tolerance!r}")
        if self.algo != "safe_sac" and any(value != SAFE_SAC_DEFAULTS[name] for name, value in self.lambda_settings.items()):
            raise ValueError(f"{', '.join(LAMBDA_SETTINGS)} are SafeSAC's, not {self.algo!r}'s")
        if self.safety_critic not in SAFETY_CRITICS:
            raise ValueError(f"safety_critic must be one of {SAFETY_CRITICS}, got {self.safety_critic!r}")
        if self.safety_net_arch is not None:
            if not self.safety_net_arch or min(self.safety_net_arch) < 1:
                raise ValueError(f"safety_net_arch must be positive layer sizes, got {self.safety_net_arch!r}")
            if self.safety_critic != "separate":
                raise ValueError(
                    f"safety_net_arch sizes separate safety networks: use it with safety_critic 'separate', "
                    f"got {self.safety_critic!r}"
                )
        if self.algo != "safe_sac" and (self.safety_critic != "separate" or self.safety_net_arch is not None):
            raise ValueError(f"safety_critic and safety_net_arch are SafeSAC's, not {self.algo!r}'s")
        if self.learning not in LEARNING_CHOICES:
            raise ValueError(f"learning must be one of {LEARNING_CHOICES}, got {self.learning!r}")
        if self.learning == "async" and self.algo not in OFF_POLICY:
            raise ValueError(f"learning 'async' is for the off-policy algorithms {OFF_POLICY}, got algo {self.algo!r}")
        if not isinstance(self.unthrottled, bool):
            raise ValueError(f"unthrottled must be True or False, got {self.unthrottled!r}")
        if self.unthrottled and self.learning_mode != "async":
            raise ValueError(
                f"unthrottled is for asynchronous learning, got learning {self.learning!r} ({self.learning_mode})"
            )
        if self.scheduler is not None and self.scheduler not in SCHEDULERS:
            raise ValueError(f"scheduler must be one of {SCHEDULERS}, got {self.scheduler!r}")
        if self.scheduler == "room" and self.tasks != 4:
            raise ValueError(
                f"scheduler 'room' turns the robot where a walk does not fit: it needs tasks=4, got {self.tasks!r}"
            )
        if "room_scheduler_kwargs" in self.env_kwargs_extra and self.task_scheduler != "room":
            raise ValueError(
                f"env_kwargs room_scheduler_kwargs are the room scheduler's knobs: the run's scheduler is "
                f"{self.task_scheduler!r} (tasks={self.tasks!r})"
            )
        if self.terrain not in TERRAINS:
            raise ValueError(f"unknown terrain {self.terrain!r}; choose one of {sorted(TERRAINS)}")
        if self.workspace not in WORKSPACE_PRESETS:
            raise ValueError(f"unknown workspace {self.workspace!r}; choose one of {sorted(WORKSPACE_PRESETS)}")
        # the boundary band's checks, with their messages naming the value
        workspace = Workspace(
            *WORKSPACE_PRESETS[self.workspace], margin=self.boundary_margin, stopping_time_s=self.boundary_stopping_s
        )
        _validation.flag("room_guards", self.room_guards)
        _validation.non_negative("veer_margin", self.veer_margin)
        _validation.flag("edge_walk_in_widens", self.edge_walk_in_widens)
        extra = self.env_kwargs_extra.get("room_scheduler_kwargs")
        if extra is not None and not isinstance(extra, dict):
            raise ValueError(f"env_kwargs room_scheduler_kwargs must be a dict or None, got {extra!r}")
        _validation.flag("competent_turns_only", self.competent_turns_only)
        own = sorted(set(extra or {}) & set(OWN_ROOM_SCHEDULER_KEYWORDS))
        if own:
            raise ValueError(
                f"env_kwargs room_scheduler_kwargs: {own[0]!r} is a setting of the run's own: give it with "
                f"{OWN_ROOM_SCHEDULER_KEYWORDS[own[0]]}"
            )
        if self.room_scheduler_kwargs:  # the guards and the extras' knobs together, checked as the env will
            try:
                make_room_scheduler(workspace, self.episode_s, self.room_scheduler_kwargs)
            except ValueError as error:
                if not self.room_guards:
                    raise
                raise ValueError(
                    f"{error} (room_guards sets {self.room_guards_kwargs}: override one in --env-kwargs "
                    f"room_scheduler_kwargs, or --no-room-guards)"
                ) from None
        # the env's own checks of its edge knobs, with their messages
        _validation.non_negative("edge_halt_s", self.edge_halt_s)
        _validation.real("edge_tolerance_m", self.edge_tolerance_m, low=0.0, high=EDGE_STRIP_M, why=" (m)")
        _validation.non_negative("band_tolerance_m", self.band_tolerance_m)
        if self.band_tolerance_m > 0 and self.band_tolerance_m >= self.boundary_margin:
            raise ValueError(
                f"band_tolerance_m must be less than boundary_margin={self.boundary_margin!r} m, got {self.band_tolerance_m!r}"
            )
        _validation.non_negative("edge_walk_in_s", self.edge_walk_in_s)
        _validation.non_negative("edge_walk_in_m", self.edge_walk_in_m)
        for name in ("steps", "gradient_steps", "batch_size", "rollout_steps", "checkpoint_every", "threads"):
            if not (isinstance(getattr(self, name), int) and getattr(self, name) >= 1):
                raise ValueError(f"{name} must be a positive integer, got {getattr(self, name)!r}")
        for name in ("learning_starts", "eval_every"):
            if not (isinstance(getattr(self, name), int) and getattr(self, name) >= 0):
                raise ValueError(f"{name} must be a non-negative integer, got {getattr(self, name)!r}")
        if not (np.isfinite(self.safety_weight) and self.safety_weight >= 0):
            raise ValueError(f"safety_weight must be finite and non-negative, got {self.safety_weight!r}")
        if self.backend not in ("sim", "hardware"):
            raise ValueError(f"backend must be 'sim' or 'hardware', got {self.backend!r}")
        if self.backend == "hardware" and self.eval_every:
            raise ValueError(f"eval_every needs a second robot: use it in sim only, got eval_every={self.eval_every!r}")
        for name in ("robot_address", "pose_address"):
            _address(getattr(self, name), name)
        if self.backend == "hardware":
            # no key, an unreadable or a short one: say so now, not after the setup
            load_pose_key(load_key(self.key_file), self.pose_key_file)
        if not self.net_arch or min(self.net_arch) < 1:
            raise ValueError(f"net_arch must be positive layer sizes, got {self.net_arch!r}")

    @property
    def task_names(self) -> tuple[str, ...]:
        return ("forward",) if self.tasks == 1 else task_set(self.tasks)

    @property
    def task_scheduler(self) -> str:
        """The scheduler the run uses: ``scheduler``, or where that is ``None`` the task set's own (the room
        scheduler for four tasks, which needs the turns; the paper's for two)."""
        if self.scheduler is not None:
            return self.scheduler
        return "room" if self.tasks == 4 else "paper"

    @property
    def learning_mode(self) -> str:
        """``"lockstep"`` or ``"async"``: ``learning``, where that is ``"auto"`` async on the hardware backend (for the
        off-policy algorithms), lockstep in sim."""
        if self.learning != "auto":
            return self.learning
        return "async" if self.backend == "hardware" and self.algo in OFF_POLICY else "lockstep"

    def async_options(self) -> dict[str, Any]:
        """The asynchronous learner's settings: no more gradient steps per control step than lockstep takes, and in
        sim as many (the actor waits for them: a simulated robot is stepped faster than the learner learns); with
        ``unthrottled``, as many as the learner can take while the actor goes on."""
        if self.unthrottled:
            return dict(max_updates_per_step=None)
        wait = self.gradient_steps if self.backend == "sim" else None  # a real robot cannot wait
        return dict(max_updates_per_step=self.gradient_steps, wait_for_updates_per_step=wait)

    @property
    def lambda_settings(self) -> dict[str, Any]:
        """SafeSAC's :data:`LAMBDA_SETTINGS` of this run."""
        return {name: getattr(self, name) for name in LAMBDA_SETTINGS}

    @property
    def run_name(self) -> str:
        """The run folder's name: ``<algo>-<tasks>task-<terrain>-<workspace>-seed<seed>``, then, where any other
        setting (but those of :data:`NOT_IN_RUN_NAME`) differs from its default, ``-`` and 8 hex digits of a hash of
        those settings: two runs that differ in a setting never share a folder, and a default run's name is short."""
        name = self.readable_run_name
        differing = self.non_default_settings()
        if differing:
            name += "-" + hashlib.sha256(json.dumps(differing, sort_keys=True).encode()).hexdigest()[:8]
        return name

    @property
    def readable_run_name(self) -> str:
        """:attr:`run_name` without its hash: ``<algo>-<tasks>task-<terrain>-<workspace>-seed<seed>``."""
        algo = self.algo if self.algo == "safe_sac" else f"{self.algo}_w{self.safety_weight:g}"
        return f"{algo}-{self.tasks}task-{self.terrain}-{self.workspace}-seed{self.seed}"

    def non_default_settings(self) -> dict[str, Any]:
        """The settings that differ from their defaults, but those the readable part of :attr:`run_name` names and
        those of :data:`NOT_IN_RUN_NAME`."""
        left_out = {*NOT_IN_RUN_NAME, "algo", "safety_weight", "tasks", "terrain", "workspace", "seed"}
        return {
            field.name: _jsonable(getattr(self, field.name))
            for field in dataclasses.fields(self)
            if field.name not in left_out and getattr(self, field.name) != _default(field)
        }

    def env_kwargs(self, operator: Operator = terminal_operator) -> dict[str, Any]:
        """The env's keyword arguments; ``operator`` is the hardware backend's hook for a person (manual resets, lost
        links)."""
        hardware = {}
        if self.backend == "hardware":
            hardware = dict(
                backend="hardware",
                backend_options=dict(
                    robot_address=_address(self.robot_address, "robot_address"),
                    pose_address=_address(self.pose_address, "pose_address"),
                    operator=operator,
                    key_file=self.key_file,
                    pose_key_file=self.pose_key_file,
                ),
            )
        return dict(
            **hardware,
            terrain=self.terrain,
            workspace=self.workspace,
            tasks=None if self.tasks == 1 else self.tasks,
            **({} if self.tasks == 1 else dict(scheduler=self.task_scheduler)),
            task="forward",
            reward_scale=self.reward_scale,
            drift_weight=self.drift_weight,
            boundary_margin=self.boundary_margin,
            boundary_stopping_s=self.boundary_stopping_s,
            edge_halt_s=self.edge_halt_s,
            edge_tolerance_m=self.edge_tolerance_m,
            band_tolerance_m=self.band_tolerance_m,
            edge_walk_in_s=self.edge_walk_in_s,
            edge_walk_in_m=self.edge_walk_in_m,
            edge_walk_in_widens=self.edge_walk_in_widens,
            episode_duration_s=self.episode_s,
            **({"room_scheduler_kwargs": self.room_scheduler_kwargs} if self.room_scheduler_kwargs else {}),
        )

    @property
    def band_kwargs(self) -> dict[str, Any]:
        """The env's keywords of the band, its edge strip and the walk in (``boundary_*``, ``band_*``, ``edge_*``): what
        a scripted walker takes of this run's settings (``bench.early_gait``)."""
        return {key: value for key, value in self.env_kwargs().items() if key.startswith(("boundary_", "band_", "edge_"))}

    @property
    def room_scheduler_kwargs(self) -> dict[str, Any]:
        """The room scheduler's knobs: :attr:`room_guards_kwargs` with ``room_guards``, then ``--env-kwargs
        room_scheduler_kwargs`` over them key by key, and ``competent_turns_only`` where set; none for a run without
        the room scheduler."""
        if self.tasks == 1 or self.task_scheduler != "room":
            return {}
        return {
            **(self.room_guards_kwargs if self.room_guards else {}),
            **(self.env_kwargs_extra.get("room_scheduler_kwargs") or {}),
            **({"competent_turns_only": True} if self.competent_turns_only else {}),
        }

    @property
    def room_guards_kwargs(self) -> dict[str, Any]:
        """The knobs that ``room_guards`` sets: :data:`ROOM_GUARDS` and the run's ``veer_margin``."""
        return {**ROOM_GUARDS, "veer_margin": self.veer_margin}

    def save(self, path: Path) -> None:
        write_atomic(path, json.dumps(dataclasses.asdict(self), indent=2))

    @property
    def episode_steps(self) -> int:
        """The control steps of an episode that reaches the time limit."""
        return int(round(self.episode_s / CONTROL_PERIOD_S))

    @classmethod
    def load(cls, path: Path) -> TrainConfig:
        """A run's ``config.json``, as the run ran (:func:`saved_config` without its one-line errors)."""
        return cls(**{**SETTINGS_BEFORE_THEIR_FLAGS, **_now_settings(json.loads(path.read_text()))})


def _address(text: str, name: str) -> tuple[str, int]:
    host, _, port = text.rpartition(":")
    if not (host and port.isdigit() and 0 < int(port) < 65536):
        raise ValueError(f"{name} must be host:port, got {text!r}")
    return host, int(port)


def make_env(config: TrainConfig, operator: Operator = terminal_operator, **overrides: Any) -> gym.Env:
    """The training env: ``MinitaurReal-v0`` with the run's knobs, and the fixed safety penalty for the baselines;
    ``operator``: the hardware backend's hook for a person (default: a prompt in this terminal)."""
    # the extras' room_scheduler_kwargs come merged over the guards' key by key (env_kwargs)
    extras = {name: value for name, value in config.env_kwargs_extra.items() if name != "room_scheduler_kwargs"}
    kwargs = {**config.env_kwargs(operator), **extras, **overrides}
    if kwargs.get("scheduler") != "room" and "room_scheduler_kwargs" not in overrides:  # the guards are the room's
        kwargs.pop("room_scheduler_kwargs", None)
    if kwargs.get("tasks") is None:  # one fixed task (an evaluation's): nothing to schedule
        kwargs.pop("scheduler", None)
        kwargs.pop("room_scheduler_kwargs", None)
    env = gym.make("MinitaurReal-v0", **kwargs)
    if config.algo != "safe_sac":
        env = SafetyPenaltyWrapper(env, config.safety_weight)
    return env


def make_model(config: TrainConfig, env: gym.Env, log_dir: Path) -> MultiTaskSafeSAC | BaseAlgorithm:
    """One learner per task (off-policy algorithms), or one stock PPO for the single-task baseline."""
    kwargs: dict[str, Any] = dict(policy_kwargs=dict(net_arch=list(config.net_arch)))
    if config.algo == "ppo":
        kwargs.update(batch_size=min(64, config.rollout_steps))
        _add_algo_kwargs(kwargs, config.algo_kwargs)
        model = PPO("MlpPolicy", env, n_steps=config.rollout_steps, seed=config.seed, **kwargs)
        model.set_logger(configure(str(log_dir / "forward"), ["csv"]))
        return model
    kwargs.update(learning_starts=config.learning_starts, batch_size=config.batch_size, buffer_size=buffer_size(config))
    if config.algo == "safe_sac":
        kwargs.update(config.lambda_settings)
        kwargs["policy_kwargs"].update(safety_critic=config.safety_critic)
        if config.safety_net_arch is not None:
            kwargs["policy_kwargs"].update(safety_net_arch=list(config.safety_net_arch))
    _add_algo_kwargs(kwargs, config.algo_kwargs)
    return MultiTaskSafeSAC(
        "MlpPolicy",
        env,
        tasks=config.task_names,
        learner_class=ALGOS[config.algo],
        gradient_steps=config.gradient_steps,
        seed=config.seed,
        log_dir=log_dir,
        learner_kwargs=kwargs,
        learning=config.learning_mode,
        async_options=config.async_options(),
    )


def _add_algo_kwargs(kwargs: dict[str, Any], algo_kwargs: dict[str, Any]) -> None:
    """``--algo-kwargs`` over a learner's keywords; its ``policy_kwargs`` go into the run's own (``net_arch``, the
    safety critic's), not in their place."""
    extra = dict(algo_kwargs)
    kwargs["policy_kwargs"] = {**kwargs["policy_kwargs"], **(extra.pop("policy_kwargs", None) or {})}
    kwargs.update(extra)


def buffer_size(config: TrainConfig) -> int:
    """Replay buffer rows per learner: a learner never holds more than the run's steps; SB3's default of 1M rows
    would make every checkpoint pickle about 1 GB of empty buffer per task. Sampling is the same: SB3 samples from
    the filled part."""
    return min(1_000_000, config.steps)


def grow_replay_buffer(learner: BaseAlgorithm, size: int) -> None:
    """Give a learner's replay buffer room for ``size`` rows, its transitions kept (a resumed run made longer).

    A buffer that has wrapped round already (its oldest transitions overwritten) stays as it is.
    """
    buffer = learner.replay_buffer
    old = buffer.buffer_size
    if size <= old:
        return
    if buffer.full:
        if learner.num_timesteps != old:
            return
        buffer.pos, buffer.full = old, False  # exactly full: nothing overwritten yet
    for name, value in vars(buffer).items():  # every per-row array: observations, actions, rewards, safety, ...
        if isinstance(value, np.ndarray) and value.ndim >= 1 and value.shape[0] == old:
            grown = np.zeros((size, *value.shape[1:]), dtype=value.dtype)
            grown[:old] = value
            setattr(buffer, name, grown)
    buffer.buffer_size = learner.buffer_size = size


def load_model(config: TrainConfig, env: gym.Env, folder: Path) -> MultiTaskSafeSAC | BaseAlgorithm:
    """A model saved by :func:`save_model`, replay buffers included; its logs go nowhere until :func:`set_log_dir`
    (a checkpoint that fails its checks after loading leaves no log files behind)."""
    if config.algo == "ppo":
        model = PPO.load(folder / "forward.zip", env=env)
        model._last_obs = None  # noqa: SLF001 (SB3 then resets the new env, which takes up the saved robot)
        return model
    return MultiTaskSafeSAC.load(
        folder, env=env, learner_class=ALGOS[config.algo], learning=config.learning_mode, async_options=config.async_options()
    )


def set_log_dir(model: MultiTaskSafeSAC | BaseAlgorithm, log_dir: Path) -> None:
    """Send a model's SB3 CSV logs to ``log_dir`` (``<task>/progress.csv``, and the set's ``progress.csv``)."""
    if isinstance(model, MultiTaskSafeSAC):
        model.set_log_dir(log_dir)
    else:
        model.set_logger(configure(str(log_dir / "forward"), ["csv"]))


def close_logs(model: MultiTaskSafeSAC | BaseAlgorithm) -> None:
    """Close a model's CSV log files."""
    if isinstance(model, MultiTaskSafeSAC):
        model.close_logs()
    elif getattr(model, "_logger", None) is not None:
        model.logger.close()


def save_model(model: MultiTaskSafeSAC | BaseAlgorithm, folder: Path, include_replay_buffers: bool) -> None:
    if isinstance(model, MultiTaskSafeSAC):
        model.save(folder, include_replay_buffers=include_replay_buffers)
    else:
        folder.mkdir(parents=True, exist_ok=True)
        model.save(folder / "forward.zip")


def policy_for(model: MultiTaskSafeSAC | BaseAlgorithm, task: str):
    """``obs -> action`` of one task's policy, deterministic."""
    if isinstance(model, MultiTaskSafeSAC):
        return lambda obs: model.predict(obs, task=task, deterministic=True)[0]
    return lambda obs: model.predict(obs, deterministic=True)[0]


def task_timesteps(model: MultiTaskSafeSAC | BaseAlgorithm, task: str) -> int:
    if isinstance(model, MultiTaskSafeSAC):
        return model.learners[task].num_timesteps
    return model.num_timesteps


def play_episode(policy, env: gym.Env, task: str, obs: np.ndarray, info: dict[str, Any]) -> dict[str, Any]:
    """Play ``policy`` (``obs -> action``) from a reset's ``obs`` and ``info`` to the episode's end: its steps,
    whether it fell, the mean speed along the task direction (m/s), the mean yaw rate (rad/s: the net veer) and the
    mean ``|yaw rate|`` (rad/s: the veer and the torso's sway), the drift across the direction it started facing (m)
    and how it ended (``"fall"``, the truncation reason or ``"truncated"``)."""
    x0, y0, yaw0 = info["x"], info["y"], info["yaw"]
    direction = -1.0 if task == "backward" else 1.0
    speed, yaw_rate, abs_yaw_rate, steps, terminated, done = 0.0, 0.0, 0.0, 0, False, False
    while not done:
        obs, _, terminated, truncated, info = env.step(policy(obs))
        speed += direction * info["forward_velocity"]
        yaw_rate += info["yaw_rate"]
        abs_yaw_rate += abs(info["yaw_rate"])
        steps += 1
        done = terminated or truncated
    drift = float(np.array([info["x"] - x0, info["y"] - y0]) @ [-np.sin(yaw0), np.cos(yaw0)])
    end = "fall" if terminated else info.get("truncation_reason") or "truncated"
    return dict(
        steps=steps,
        fell=bool(terminated),
        speed_m_s=speed / steps,
        yaw_rate_rad_s=yaw_rate / steps,
        abs_yaw_rate_rad_s=abs_yaw_rate / steps,
        drift_m=drift,
        end=end,
    )


def evaluate(policy, env: gym.Env, task: str, seed: int) -> dict[str, Any]:
    """One deterministic episode of ``task`` from the workspace centre: :func:`play_episode`'s figures that
    ``eval.csv`` keeps (:data:`EVAL_COLUMNS`). ``env`` is a single-task env of ``task``."""
    result = play_episode(policy, env, task, *env.reset(seed=seed))
    return {name: result[name] for name in EVAL_COLUMNS if name in result}


def checkpoint_due(step: int, last: int, every: int, episode_steps: int, episode_ended: bool) -> bool:
    """Whether a periodic checkpoint is taken now, at a rollout start: at the first episode end at or after the
    multiple of ``every`` that follows ``last`` (the step of the last checkpoint, or of the last try), so that a
    resumed run starts where the unbroken one starts a new episode; failing that (PPO, whose rollouts rarely end
    with an episode; an env whose episodes never end) once ``episode_steps`` more steps have gone by, mid-episode.

    :param step: the steps taken
    :param last: the step of the last checkpoint (or of the last failed try)
    :param every: ``checkpoint_every``
    :param episode_steps: the steps of an episode that reaches the time limit
    :param episode_ended: whether the last step ended an episode
    """
    return episode_end_from((last // every + 1) * every, step, episode_steps, episode_ended)


def episode_end_from(due: int, step: int, episode_steps: int, episode_ended: bool) -> bool:
    """Whether ``step`` is the first rollout start at or after ``due`` where a checkpoint holds no episode under way
    (the last step ended one), or, failing that, ``episode_steps`` past ``due``: :func:`checkpoint_due`'s rule, and the
    stop that :meth:`TrainingRun.request_stop` asks for."""
    return step >= due and (episode_ended or step >= due + episode_steps)


class CheckpointAndEvalCallback(BaseCallback):
    """A checkpoint that a killed run resumes from at the first episode end after every ``checkpoint_every`` control
    steps (:func:`checkpoint_due`); every ``eval_every`` steps, one deterministic episode per task on a separate
    evaluation env.

    The checkpoint is taken at the start of a rollout: with the multi-task learner every control step is a rollout,
    so the previous step's transition is in its replay buffer and its gradient steps are taken (SB3's ``on_step``
    comes before the transition is stored). Taken right after an episode ended (the env reset already), it holds no
    episode under way: a resumed run goes on exactly as the unbroken one. PPO's rollouts are ``rollout_steps`` long:
    its checkpoint comes at a rollout start, when its rollout buffer is empty, mostly mid-episode.
    """

    def __init__(self, run: TrainingRun) -> None:
        super().__init__()
        self.run = run
        self._episode_ended = False

    def _on_step(self) -> bool:
        if self.run.stopped:  # the step after the stop's checkpoint: the resumed run takes it again
            return False
        config, step = self.run.config, self.run.model.num_timesteps
        self._episode_ended = bool(np.any(self.locals["dones"]))
        if config.eval_every and step % config.eval_every == 0:
            self.run.evaluate()
        return True

    def _on_rollout_start(self) -> None:
        config, step, run = self.run.config, self.run.model.num_timesteps, self.run
        if run.stop_requested_at is not None and episode_end_from(
            run.stop_requested_at, step, config.episode_steps, self._episode_ended
        ):
            # SB3 stops at the next step's callback (a rollout start cannot stop it). A checkpoint that could not be
            # written (the disk full) stops nothing: the run goes on and tries again at the next episode end.
            run.stopped = run.checkpoint()
            if not run.stopped:
                run.stop_requested_at = step
            return
        last = max(run.checkpointed_at, run.checkpoint_tried_at)
        if checkpoint_due(step, last, config.checkpoint_every, config.episode_steps, self._episode_ended):
            run.checkpoint()


def _sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with path.open("rb") as file:
        for block in iter(lambda: file.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def _one_line(error: BaseException) -> str:
    return " ".join(f"{type(error).__name__}: {error}".split())


def _action_space(model: MultiTaskSafeSAC | BaseAlgorithm):
    # The multi-task learners share the env's action space, and with it its random stream (warm-up actions).
    return model.env.action_space if isinstance(model, MultiTaskSafeSAC) else model.action_space


def rng_state(model: MultiTaskSafeSAC | BaseAlgorithm) -> dict[str, Any]:
    """The random generators a run draws from: Python's, NumPy's (replay sampling), torch's (the policies'
    sampling, on the CPU and, where CUDA is available, on every GPU: SB3's device "auto" puts the networks there)
    and the action space's (the warm-up's random actions)."""
    return dict(
        python=random.getstate(),
        numpy=np.random.get_state(),
        torch=th.get_rng_state(),
        cuda=th.cuda.get_rng_state_all() if th.cuda.is_available() else None,
        action_space=_action_space(model).np_random.bit_generator.state,
    )


def set_rng_state(model: MultiTaskSafeSAC | BaseAlgorithm, state: dict[str, Any]) -> None:
    """Restore :func:`rng_state` (after loading: SB3's load seeds the generators afresh). The GPUs' states are
    restored where the run goes on with as many GPUs as it was saved with; elsewhere (no CUDA, another count) the
    run goes on, but is not the unbroken run's bit for bit.

    :raises ValueError: if a state is not one these versions of Python, NumPy and torch restore
    """
    random.setstate(state["python"])
    np.random.set_state(state["numpy"])
    th.set_rng_state(state["torch"])
    cuda = state.get("cuda")
    if cuda is not None and th.cuda.is_available() and len(cuda) == th.cuda.device_count():
        th.cuda.set_rng_state_all(cuda)
    space = _action_space(model)
    if isinstance(model, MultiTaskSafeSAC):
        for learner in model.learners.values():  # SB3's load gives each learner its own copy of the space
            learner.action_space = space
    space.np_random.bit_generator.state = state["action_space"]


@dataclass
class _Checkpoint:
    """A checkpoint folder whose files are whole, and what it holds beside the models."""

    folder: Path
    num_timesteps: int
    episodes: pd.DataFrame
    path: pd.DataFrame
    eval_rows: pd.DataFrame
    effort: dict[str, Any]
    rng: dict[str, Any]
    learner_steps: dict[str, int]


def verify_checkpoint(folder: Path, config: TrainConfig) -> _Checkpoint:
    """Check a checkpoint before anything is taken from it: every file the run needs is there, with the size and
    SHA-256 recorded when it was written (a truncated or half-written file is caught here), the zips open and their
    members read, the JSON files parse, the pickles load, the tables have their columns, and the steps agree (the
    learners' with the checkpoint's, the episode rows' with both).

    :raises CheckpointError: naming the folder, the file and what is wrong, in one line
    """
    name = folder.name

    def fail(message: str) -> CheckpointError:
        return CheckpointError(f"{name}: {message}", folder)

    state_file = folder / "state.json"
    if not state_file.is_file():
        raise fail("no state.json (a checkpoint whose writing did not finish)")
    try:
        state = json.loads(state_file.read_text())
        num_timesteps, files = int(state["num_timesteps"]), dict(state["files"])
    except (json.JSONDecodeError, KeyError, TypeError, ValueError) as error:
        raise fail(f"state.json is damaged ({_one_line(error)})") from None
    if config.algo == "ppo":
        needed = ["forward.zip"]
    else:
        needed = ["multitask.json"] + [f"{task}{suffix}" for task in config.task_names for suffix in (".zip", "_buffer.pkl")]
    needed += ["episodes.csv", "path.csv", "eval.csv", "effort.json", "rng.pkl", "env/env.json"]
    for relative in needed:
        if relative not in files:
            kind = "replay buffer " if relative.endswith("_buffer.pkl") else ""
            raise fail(f"missing {kind}{relative}")
    for relative, recorded in files.items():
        path = folder / relative
        if not path.is_file():
            kind = "replay buffer " if relative.endswith("_buffer.pkl") else ""
            raise fail(f"missing {kind}{relative}")
        size = path.stat().st_size
        if size != recorded["bytes"]:
            raise fail(f"{relative} is truncated or changed: {size} bytes, written with {recorded['bytes']}")
        if _sha256(path) != recorded["sha256"]:
            raise fail(f"{relative} is damaged: its SHA-256 is not the one it was written with")
    for relative in needed:
        path = folder / relative
        try:
            if path.suffix == ".zip":
                with zipfile.ZipFile(path) as archive:
                    bad = archive.testzip()  # reads every member, checking its CRC
                    members = set(archive.namelist())
                if bad is not None:
                    raise ValueError(f"member {bad} is damaged")
                # A cut file can end inside a stored member that is a zip itself (torch's .pth): zipfile then reads
                # that one, whole. An SB3 model's own members say which it is.
                if not {"data", "policy.pth"} <= members:
                    raise ValueError(f"not an SB3 model: its members are {sorted(members)}")
            elif path.suffix == ".json":
                json.loads(path.read_text())
        except (zipfile.BadZipFile, json.JSONDecodeError, OSError, ValueError) as error:
            raise fail(f"{relative} is damaged ({_one_line(error)})") from None
    tables = {}
    for relative, columns in (("episodes.csv", EPISODE_COLUMNS), ("path.csv", PATH_COLUMNS), ("eval.csv", EVAL_COLUMNS)):
        try:
            table = pd.read_csv(folder / relative)
        except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError) as error:
            raise fail(f"{relative} is damaged ({_one_line(error)})") from None
        if list(table.columns) != columns:
            raise fail(f"{relative} has columns {list(table.columns)}, expected {columns}")
        tables[relative] = table
    try:
        rng = pickle.loads((folder / "rng.pkl").read_bytes())
        effort = json.loads((folder / "effort.json").read_text())
        finished, running = int(effort["finished_episodes"]), dict(effort["running"])
    except (pickle.UnpicklingError, EOFError, KeyError, TypeError, ValueError, AttributeError) as error:
        raise fail(f"rng.pkl or effort.json is damaged ({_one_line(error)})") from None
    episodes = tables["episodes.csv"]
    if len(episodes) != finished + len(running):
        raise fail(f"episodes.csv has {len(episodes)} rows, effort.json {finished} finished and {len(running)} under way")
    steps = pd.to_numeric(episodes["steps"], errors="coerce")
    if steps.isna().any() or int(steps.sum()) != num_timesteps:
        raise fail(f"episodes.csv accounts for {steps.sum()} steps, the checkpoint is at step {num_timesteps}")
    learner_steps = {"forward": num_timesteps}
    if config.algo != "ppo":
        meta = json.loads((folder / "multitask.json").read_text())
        learner_steps = {task: int(meta["num_timesteps"][task]) for task in config.task_names}
        if sum(learner_steps.values()) != num_timesteps:
            raise fail(f"multitask.json's learners took {sum(learner_steps.values())} steps, state.json says {num_timesteps}")
    return _Checkpoint(folder, num_timesteps, episodes, tables["path.csv"], tables["eval.csv"], effort, rng, learner_steps)


def resumable_folder(out: Path, config: TrainConfig) -> Path:
    """The folder ``--resume`` continues: the configuration's own (:attr:`TrainConfig.run_name`) where it holds a
    run, else the only run under ``out`` of the same algorithm, tasks, terrain, workspace and seed whatever its other
    settings (``--resume`` need not repeat them); where there are several, none of them.

    :raises FileNotFoundError: if several runs match and none is the configuration's own, naming them
    """
    own = out / config.run_name
    if (own / "config.json").exists():
        return own
    readable = config.readable_run_name
    matches = sorted(
        folder
        for folder in out.glob(glob.escape(readable) + "*")
        if re.fullmatch(re.escape(readable) + r"(-[0-9a-f]{8})?", folder.name) and (folder / "config.json").exists()
    )
    if len(matches) > 1:
        names = ", ".join(folder.name for folder in matches)
        raise FileNotFoundError(
            f"nothing to resume at {own}, and {len(matches)} runs like it ({names}): give the run's settings"
        )
    return matches[0] if matches else own


def _now_settings(fields: dict[str, Any]) -> dict[str, Any]:
    """``fields`` with the env keywords given through ``env_kwargs_extra`` that have since become settings of their
    own (:data:`ENV_KWARGS_NOW_SETTINGS`), and the room scheduler's keywords given through its
    ``room_scheduler_kwargs`` that have (:data:`OWN_ROOM_SCHEDULER_KEYWORDS`), moved to those settings."""
    extras = fields.get("env_kwargs_extra")
    if not isinstance(extras, dict):
        return fields
    moved = {name: extras[name] for name in ENV_KWARGS_NOW_SETTINGS if name in extras}
    kept = {name: value for name, value in extras.items() if name not in ENV_KWARGS_NOW_SETTINGS}
    scheduler_kwargs = kept.get("room_scheduler_kwargs")
    if isinstance(scheduler_kwargs, dict) and set(scheduler_kwargs) & set(OWN_ROOM_SCHEDULER_KEYWORDS):
        moved |= {name: value for name, value in scheduler_kwargs.items() if name in OWN_ROOM_SCHEDULER_KEYWORDS}
        left = {name: value for name, value in scheduler_kwargs.items() if name not in OWN_ROOM_SCHEDULER_KEYWORDS}
        kept = {name: value for name, value in kept.items() if name != "room_scheduler_kwargs"}
        kept |= {"room_scheduler_kwargs": left} if left else {}
    return {**fields, **moved, "env_kwargs_extra": kept} if moved else fields


def saved_config(config_file: Path, **overrides: Any) -> TrainConfig:
    """The configuration a run saved (with ``overrides``: e.g. ``backend="sim"`` to play a hardware run in the
    simulator, which then needs no link key), or a one-line error saying why it cannot be taken up."""
    try:
        fields = json.loads(config_file.read_text())
        if not isinstance(fields, dict):
            raise TypeError(f"not a JSON object: {type(fields).__name__}")
        # A setting the run's code did not have yet: the value that code ran with, not today's default.
        return TrainConfig(**{**SETTINGS_BEFORE_THEIR_FLAGS, **_now_settings(fields), **overrides})
    except LinkKeyError as error:  # the file is whole: the hardware run's key is missing on this machine
        raise CheckpointError(f"cannot resume {config_file.parent}: {_one_line(error)}") from None
    except (json.JSONDecodeError, UnicodeDecodeError, TypeError, ValueError) as error:
        raise CheckpointError(f"{config_file} is damaged ({_one_line(error)})") from None


class TrainingRun:
    """A run folder and everything in it: make or resume, learn, checkpoint, evaluate, plot.

    A resumed run takes up the latest whole checkpoint (:func:`verify_checkpoint`; the one before if the latest is
    damaged, with a one-line warning): models, replay buffers (each holding its learner's steps), the tables, the
    episode under way (closed as ``interrupted``), the env's counters, the simulated robot's physical state and the
    random generators' states.

    :param config: the run's configuration
    :param out: the folder that holds the run folders
    :param resume: continue the run in ``out/<config.run_name>`` from its checkpoint; the saved configuration is
        the run's, ``config.steps`` its new length (``keep_steps``: the saved length)
    :param keep_steps: with ``resume``, keep the saved run's steps (``--resume`` without ``--steps``)
    :param operator: on the hardware backend, the hook called when a person must act (a manual reset, a lost
        link); default: a prompt in this terminal
    :raises FileExistsError: without ``resume``, if the folder holds a run or run files already
    :raises FileNotFoundError: with ``resume``, if there is no configuration or no checkpoint
    :raises CheckpointError: with ``resume``, if no checkpoint is whole, or the saved configuration is damaged
        or cannot be taken up (a hardware run without its link key)
    """

    def __init__(
        self,
        config: TrainConfig,
        out: str | Path = "runs",
        resume: bool = False,
        keep_steps: bool = False,
        operator: Operator = terminal_operator,
    ) -> None:
        self.folder = Path(out) / config.run_name
        if resume:
            self.folder = resumable_folder(Path(out), config)
        config_file = self.folder / "config.json"
        if resume:
            if not config_file.exists():
                raise FileNotFoundError(f"nothing to resume: {config_file} does not exist")
            saved = saved_config(config_file)
            # The run is what it was; only its length may change on resume.
            config = saved if keep_steps else dataclasses.replace(saved, steps=config.steps)
            candidates = self._checkpoints(saved)
        elif config_file.exists():
            raise FileExistsError(f"{self.folder} holds a run already: pass --resume to continue it, or another --out")
        else:
            present = [name for name in RUN_FILES if (self.folder / name).exists()]
            if present:
                raise FileExistsError(
                    f"{self.folder} holds run files ({', '.join(present)}) but no config.json: not written over; "
                    f"move them away or choose another --out"
                )
        self.config = config
        set_threads(config.threads)
        log_dir = self.folder / "logs" / f"segment{_next_segment(self.folder / 'logs')}"  # SB3's CSV writer truncates
        self.env = make_env(config, operator)
        self.effort = HumanEffortCallback(log_dir=self.folder)
        self.eval_rows: list[dict[str, Any]] = []
        self._eval_envs: dict[str, gym.Env] = {}
        try:
            self.model = self._resume(candidates, log_dir) if resume else make_model(config, self.env, log_dir)
        except BaseException:
            self.env.close()
            raise
        self.resumed_from = self.model.num_timesteps
        self.checkpointed_at = self.resumed_from
        self.checkpoint_tried_at = self.resumed_from  # the step of the last checkpoint, or of the last that failed
        self.stop_requested_at: int | None = None
        self.stopped = False
        self.folder.mkdir(parents=True, exist_ok=True)
        config.save(config_file)

    @property
    def checkpointed(self) -> bool:
        """Whether the folder holds a checkpoint for ``--resume`` (whole or not: resuming checks it)."""
        return any((self.folder / name / "state.json").exists() for name in (LATEST, NEW, PREVIOUS))

    def _checkpoints(self, config: TrainConfig) -> list[_Checkpoint | CheckpointError]:
        """The run's checkpoint folders, verified: the whole ones newest first, then what is wrong with the others."""
        found = [self.folder / name for name in (LATEST, NEW, PREVIOUS) if (self.folder / name).is_dir()]
        # A checkpoint.new without state.json is one a kill interrupted while it was written: nothing to report.
        found = [folder for folder in found if folder.name != NEW or (folder / "state.json").exists()]
        if not found:
            raise FileNotFoundError(
                f"nothing to resume: {self.folder} has no checkpoint ({LATEST}/ or {PREVIOUS}/; the run stopped before "
                f"its first one, at step {config.checkpoint_every}): remove the folder to start it again"
            )
        good, bad = [], []
        for folder in found:
            try:
                good.append(verify_checkpoint(folder, config))
            except CheckpointError as error:
                bad.append(error)
        return sorted(good, key=lambda checkpoint: -checkpoint.num_timesteps) + bad

    def _resume(self, candidates: list[_Checkpoint | CheckpointError], log_dir: Path) -> MultiTaskSafeSAC | BaseAlgorithm:
        bad = [c for c in candidates if isinstance(c, CheckpointError)]
        for checkpoint in (c for c in candidates if isinstance(c, _Checkpoint)):
            try:
                model = self._load_checkpoint(checkpoint)
            except CheckpointError as error:
                bad.append(error)
                continue
            set_log_dir(model, log_dir)  # only now: a checkpoint that fails leaves no log folder behind
            if bad:
                problems = "; ".join(map(str, bad))
                where = f"resuming from {checkpoint.folder.name} at step {checkpoint.num_timesteps}"
                print(f"warning: {problems}: {where}", file=sys.stderr, flush=True)
            self._set_aside(bad, checkpoint)
            return model
        raise CheckpointError(f"cannot resume {self.folder}: {'; '.join(map(str, bad))}")

    def _load_checkpoint(self, checkpoint: _Checkpoint) -> MultiTaskSafeSAC | BaseAlgorithm:
        """Load a verified checkpoint and take it up: models, buffers, tables, env and robot, random generators.
        Nothing is written: a checkpoint that fails here leaves the run folder as it was."""
        folder, name = checkpoint.folder, checkpoint.folder.name
        try:
            model = load_model(self.config, self.env, folder)
        except Exception as error:  # noqa: BLE001 (a damaged pickle can raise almost anything: name it, in one line)
            raise CheckpointError(f"{name}: the models do not load ({_one_line(error)})", folder) from None
        if isinstance(model, MultiTaskSafeSAC):
            for task, learner in model.learners.items():
                buffer, expected = learner.replay_buffer, checkpoint.learner_steps[task]
                if learner.num_timesteps != expected:
                    message = f"{task}.zip took {learner.num_timesteps} steps, multitask.json says {expected}"
                    raise CheckpointError(f"{name}: {message}", folder)
                # Every step taken is in the buffer, none lost at the checkpoint (a full buffer wraps round)
                if buffer is None or buffer.size() != min(expected, buffer.buffer_size):
                    size = None if buffer is None else buffer.size()
                    message = f"{task}_buffer.pkl holds {size} transitions, its learner took {expected} steps"
                    raise CheckpointError(f"{name}: {message}", folder)
            for learner in model.learners.values():  # a run made longer on resume: room for all its steps
                grow_replay_buffer(learner, buffer_size(self.config))
        elif model.num_timesteps != checkpoint.num_timesteps:
            message = f"forward.zip took {model.num_timesteps} steps, state.json says {checkpoint.num_timesteps}"
            raise CheckpointError(f"{name}: {message}", folder)
        try:
            set_rng_state(model, checkpoint.rng)
        except Exception as error:  # noqa: BLE001 (a state of other versions of Python, NumPy, torch: name it)
            raise CheckpointError(f"{name}: rng.pkl does not restore ({_one_line(error)})", folder) from None
        try:
            self.effort.load_state_dict(checkpoint.effort, checkpoint.episodes, checkpoint.path)
            self.env.unwrapped.restore_resume_state(folder / "env")
        except (FileNotFoundError, ValueError, KeyError, TypeError) as error:
            raise CheckpointError(f"{name}: the saved env state does not load ({_one_line(error)})", folder) from None
        self.eval_rows = checkpoint.eval_rows.to_dict("records")
        return model

    def _set_aside(self, bad: list[CheckpointError], chosen: _Checkpoint) -> None:
        """Keep the damaged checkpoints out of the rotation (renamed ``<name>.damaged``), and finish a rotation that a
        kill interrupted, so that the next checkpoint keeps the one resumed from as the previous one."""
        for error in bad:
            if error.folder is not None and error.folder.exists():
                target = error.folder.with_name(error.folder.name + ".damaged")
                shutil.rmtree(target, ignore_errors=True)
                os.replace(error.folder, target)
        if chosen.folder.name == NEW:
            self._rotate()

    def learn(self, progress_bar: bool = True, callbacks: Sequence[BaseCallback] = ()) -> TrainingRun:
        """Train up to ``config.steps`` control steps in all, then save the final models and the plots; or, once
        :meth:`request_stop` was called, stop at the checkpoint it asks for (:attr:`stopped`), with no final models.

        :param callbacks: SB3 callbacks to run beside the run's own (effort, checkpoints, evaluations, timing)
        """
        self.stop_requested_at, self.stopped = None, False  # a stopped run's object may learn on
        remaining = self.config.steps - self.model.num_timesteps
        if remaining > 0:
            callbacks = [self.effort, CheckpointAndEvalCallback(self), ControlTimingCallback(), *callbacks]
            if isinstance(self.model, MultiTaskSafeSAC):
                self.model.learn(remaining, callback=callbacks, progress_bar=progress_bar)
            else:
                self.model.learn(remaining, callback=callbacks, progress_bar=progress_bar, reset_num_timesteps=False)
        if self.stopped:  # the folder's tables are the checkpoint's: the step taken after it is not kept
            return self
        self.effort.save()
        self._save_eval()
        self._save_final()
        if self.model.num_timesteps != self.checkpointed_at or not (self.folder / LATEST).exists():
            self.checkpoint()
        self.plot()
        return self

    def request_stop(self) -> None:
        """Ask :meth:`learn` to stop at the next checkpoint that a resumed run goes on from exactly as the unbroken one:
        at the first episode end from now on (an episode's length later where episodes do not end, as with PPO's
        rollouts). ``python -m train.train`` asks for it at Ctrl-C."""
        if self.stop_requested_at is None:
            self.stop_requested_at = self.model.num_timesteps

    def _save_final(self) -> None:
        """The final models, written beside the ones before (``final.new``) and swapped in: never half a set."""
        final, new, old = (self.folder / name for name in ("final", "final.new", "final.old"))
        shutil.rmtree(new, ignore_errors=True)
        save_model(self.model, new, include_replay_buffers=False)
        fsync_tree(new)
        if final.exists():
            shutil.rmtree(old, ignore_errors=True)
            os.replace(final, old)
        os.replace(new, final)
        shutil.rmtree(old, ignore_errors=True)
        fsync_dir(self.folder)

    def checkpoint(self) -> bool:
        """Write a checkpoint, beside the latest one, then swap it in by renames; the latest becomes the previous.

        It holds the models and replay buffers, the tables (with the episode under way, if any), the callback's and
        env's state (counters, task, the simulated robot's physical state), the random generators' states, and last
        ``state.json``: the step and each file's size and SHA-256, which :func:`verify_checkpoint` checks. Every file
        and folder is flushed to disk before the renames. A kill at any moment leaves the latest or the previous
        checkpoint whole. A write that fails (``OSError``: a full disk) removes ``checkpoint.new``, says so in one
        line on stderr, and training goes on, the checkpoints before kept; the next one is tried
        ``checkpoint_every`` steps later.

        :return: whether the checkpoint was written
        """
        new, step = self.folder / NEW, self.model.num_timesteps
        self.checkpoint_tried_at = step
        try:
            shutil.rmtree(new, ignore_errors=True)
            if isinstance(self.model, MultiTaskSafeSAC):
                self.model.dump_logs()  # the SB3 logs' last rows, before the state they describe is saved
            save_model(self.model, new, include_replay_buffers=True)
            self.effort.save(new)
            write_atomic(new / "eval.csv", pd.DataFrame(self.eval_rows, columns=EVAL_COLUMNS).to_csv(index=False))
            write_atomic(new / "effort.json", json.dumps(self.effort.state_dict()))
            (new / "env").mkdir()
            self.env.unwrapped.save_resume_state(new / "env")
            write_atomic(new / "rng.pkl", pickle.dumps(rng_state(self.model)))
            files = {
                str(path.relative_to(new)): dict(bytes=path.stat().st_size, sha256=_sha256(path))
                for path in sorted(new.rglob("*"))
                if path.is_file()
            }
            state = dict(num_timesteps=step, time=time.time(), files=files)
            write_atomic(new / "state.json", json.dumps(state, indent=1))
            fsync_tree(new)
        except OSError as error:
            shutil.rmtree(new, ignore_errors=True)
            latest = self.folder / LATEST
            kept = f"the latest checkpoint stays at step {self.checkpointed_at}" if latest.exists() else "no checkpoint yet"
            print(f"warning: checkpoint at step {step} not written ({_one_line(error)}); {kept}", file=sys.stderr, flush=True)
            return False
        self._rotate()
        self.checkpointed_at = step
        self.effort.save()
        self._save_eval()
        return True

    def _rotate(self) -> None:
        """checkpoint.new becomes the latest, the latest the previous; the previous one before goes."""
        new, latest, previous = (self.folder / name for name in (NEW, LATEST, PREVIOUS))
        if latest.exists():
            if previous.exists():
                trash = self.folder / "checkpoint.trash"  # renamed first: a kill mid-delete leaves no half checkpoint
                shutil.rmtree(trash, ignore_errors=True)
                os.replace(previous, trash)
                shutil.rmtree(trash)
            os.replace(latest, previous)
        os.replace(new, latest)
        fsync_dir(self.folder)

    def evaluate(self) -> list[dict[str, Any]]:
        """One deterministic episode per task, appended to ``eval.csv``."""
        rows = []
        for task in self.config.task_names:
            if task not in self._eval_envs:
                self._eval_envs[task] = make_env(self.config, tasks=None, task=task)
            result = evaluate(policy_for(self.model, task), self._eval_envs[task], task, seed=self.config.seed)
            rows.append(
                dict(timestep=self.model.num_timesteps, task=task, task_timesteps=task_timesteps(self.model, task), **result)
            )
        self.eval_rows += rows
        self._save_eval()
        return rows

    def _save_eval(self) -> None:
        if self.eval_rows:
            write_atomic(self.folder / "eval.csv", pd.DataFrame(self.eval_rows, columns=EVAL_COLUMNS).to_csv(index=False))

    def plot(self) -> list[Path]:
        from train.plots import plot_run

        return plot_run(self.folder)

    def close(self) -> None:
        """Close the envs and the SB3 CSV logs."""
        close_logs(self.model)
        self.env.close()
        for env in self._eval_envs.values():
            env.close()


def _next_segment(logs: Path) -> int:
    """The index of a new log segment: one past the highest there (a removed segment is never reused)."""
    indices = [int(path.name[len("segment") :]) for path in logs.glob("segment*") if path.name[len("segment") :].isdigit()]
    return max(indices, default=-1) + 1


@dataclass
class TrainCommand:
    """``python -m train.train``'s arguments: every :class:`TrainConfig` setting as a flag of its own name
    (``--learning-starts``, ``--net-arch 64 64``, ``--violation-tolerance None``), and these."""

    config: Annotated[TrainConfig, tyro.conf.arg(name="")]
    out: Path = Path("runs")
    """the folder of the run folders"""
    resume: bool = False
    """continue the run from its latest checkpoint"""
    progress_bar: bool = True
    config_file: Path | None = None
    """a JSON or YAML file of settings (another run's config.json, say), which the flags override"""


def parse_args(argv: list[str] | None = None) -> tuple[TrainConfig, Path, bool, bool, bool]:
    """The configuration, ``--out``, ``--resume``, whether to show the progress bar, and whether ``--steps`` was
    given (on resume, without it the run keeps its saved length). The flags are generated from :class:`TrainConfig`
    (``tyro``); a bad value exits with status 2 and a one-line error naming it."""
    argv = list(sys.argv[1:] if argv is None else argv)
    pre = argparse.ArgumentParser(add_help=False)
    pre.add_argument("--config-file", type=Path)
    config_file = pre.parse_known_args(argv)[0].config_file
    try:
        base = TrainConfig() if config_file is None else config_from_file(config_file)
        command = tyro.cli(TrainCommand, args=argv, default=TrainCommand(config=base), description=__doc__)
    except (ValueError, TypeError, OSError, yaml.YAMLError) as error:
        print(f"error: {_one_line(error)}", file=sys.stderr)
        raise SystemExit(2) from None
    steps_given = any(arg == "--steps" or arg.startswith("--steps=") for arg in argv)
    return command.config, command.out, command.resume, command.progress_bar, steps_given


def config_from_file(path: Path) -> TrainConfig:
    """The settings of a JSON or YAML file (a mapping of :class:`TrainConfig` fields; a run's ``config.json``). The
    settings it lacks take today's defaults.

    :raises ValueError: if it is not such a mapping, or a setting is bad
    """
    try:
        fields = yaml.safe_load(Path(path).read_text())  # JSON is YAML
    except yaml.YAMLError as error:
        raise ValueError(f"{path}: not JSON or YAML ({_one_line(error)})") from None
    if not isinstance(fields, dict):
        raise ValueError(f"{path}: not a mapping of settings")
    unknown = sorted(set(fields) - {field.name for field in dataclasses.fields(TrainConfig)})
    if unknown:
        raise ValueError(f"{path}: unknown setting(s) {unknown}")
    return TrainConfig(**_now_settings(fields))


class InterruptRequest:
    """SIGINT (Ctrl-C) as a request that a loop takes up where it is safe to stop, not an exception raised at
    whatever line it came (a ``KeyboardInterrupt`` can land mid-write, or in a callback that swallows it). The first
    sets :attr:`requested` and calls ``on_request``; with ``again_interrupts``, the next one raises
    ``KeyboardInterrupt`` at once. Installed in the main thread only (elsewhere the signal is left as it is).

    :param on_request: called at the first SIGINT
    :param again_interrupts: whether a second SIGINT interrupts at once
    """

    def __init__(self, on_request: Callable[[], None] | None = None, again_interrupts: bool = False) -> None:
        self.requested = False
        self._on_request, self._again_interrupts = on_request, again_interrupts
        self._previous = None
        if threading.current_thread() is threading.main_thread():
            self._previous = signal.signal(signal.SIGINT, self._request)

    def _request(self, signum: int, frame: Any) -> None:
        if self.requested and self._again_interrupts:
            raise KeyboardInterrupt
        self.requested = True
        if self._on_request is not None:
            self._on_request()

    def check(self) -> None:
        """:raises KeyboardInterrupt: if a SIGINT came"""
        if self.requested:
            raise KeyboardInterrupt

    def restore(self) -> None:
        """Put the handler from before back."""
        if self._previous is not None:
            signal.signal(signal.SIGINT, self._previous)
            self._previous = None


def resume_command(argv: Sequence[str]) -> str:
    """The command line that continues the run that ``argv`` (``python -m train.train``'s arguments) started, with
    this interpreter (the project's environment)."""
    return shlex.join([sys.executable, "-m", "train.train", *argv, *([] if "--resume" in argv else ["--resume"])])


def main(argv: list[str] | None = None) -> None:
    argv = list(sys.argv[1:] if argv is None else argv)
    config, out, resume, progress_bar, steps_given = parse_args(argv)
    try:
        run = TrainingRun(config, out=out, resume=resume, keep_steps=not steps_given)
    except (FileExistsError, FileNotFoundError, CheckpointError) as error:
        raise SystemExit(f"error: {error}") from None
    started = time.perf_counter()

    def stop_at_a_checkpoint() -> None:
        # In a signal handler: os.write, not print (a print cut into another one raises "reentrant call").
        before = f"the checkpoint of step {run.checkpointed_at}" if run.checkpointed else "no checkpoint yet"
        message = f"\nCtrl-C: stopping at the next episode end, after a checkpoint (Ctrl-C again: stop now; {before})\n"
        os.write(sys.stderr.fileno(), message.encode())
        run.request_stop()

    interrupt = InterruptRequest(stop_at_a_checkpoint, again_interrupts=True)
    try:
        print(f"run folder: {run.folder} (from step {run.resumed_from})", flush=True)
        run.learn(progress_bar=progress_bar)
    except KeyboardInterrupt:
        run.stopped = True  # the second Ctrl-C: at once, from the last checkpoint
    finally:
        interrupt.restore()
        run.close()
    if run.stopped:
        if run.checkpointed:
            print(f"stopped; the checkpoint of step {run.checkpointed_at} continues with: {resume_command(argv)}", flush=True)
        else:
            print(
                f"stopped before the run's first checkpoint: nothing to resume; remove {run.folder} to start over", flush=True
            )
        raise SystemExit(130)  # 128 + SIGINT: a script sees that the run did not finish
    summary = run.effort.summary()
    print(f"{run.model.num_timesteps} control steps in {(time.perf_counter() - started) / 60:.1f} min")
    print(summary[["episodes", "steps", "falls", "stand_ups", "manual_resets", "reset_time_s"]].to_string())


if __name__ == "__main__":
    main()
