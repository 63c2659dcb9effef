"""The acting part of a multi-task learner, alone: each task's actor, small enough to ship and safe to load."""

from __future__ import annotations

import json
import pickle
from pathlib import Path
from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.torch_layers import FlattenExtractor
from stable_baselines3.sac.policies import Actor as SACActor
from stable_baselines3.td3.policies import Actor as TD3Actor

#: The version of the files :meth:`TaskPolicies.save` writes; a newer one is refused rather than misread.
FORMAT = 1
#: The actors a set can hold, by the name its description gives them.
ACTOR_CLASSES: dict[str, type[BasePolicy]] = {"sac": SACActor, "td3": TD3Actor}
#: The files of a saved set: the human-readable description and the weights.
DESCRIPTION_FILE = "policies.json"
WEIGHTS_FILE = "policies.pt"


class TaskPolicies:
    """
    The task policies of a :class:`~sb3_safe.MultiTaskSafeSAC` without their critics, optimizers or replay buffers:
    what a robot needs to act, a few hundred kB per task where the learner's checkpoint is several MB. Actions are
    those of the learner it came from (the same actor networks), through the same ``predict(obs, task=...)``.

    The weights are saved as tensors only (``policies.pt``, read with ``torch.load(weights_only=True)``: a file that
    holds anything else is refused, so loading one runs no code) beside a JSON description (``policies.json``: the
    tasks, the actor's architecture, the steps each task learned from and what the caller adds, e.g. the run it came
    from). SAC-family learners (SafeSAC, SAC) and TD3 are supported, with SB3's default (flattening) features
    extractor.

    :param actors: each task's actor (SB3's SAC or TD3 ``Actor``)
    :param num_timesteps: the control steps each task's policy learned from
    :param info: JSON-serialisable notes saved with the set (e.g. the run it came from)
    """

    def __init__(
        self,
        actors: dict[str, BasePolicy],
        num_timesteps: dict[str, int] | None = None,
        info: dict[str, Any] | None = None,
    ) -> None:
        if not actors:
            raise ValueError("a set of task policies needs at least one task, got none")
        first_task, first = next(iter(actors.items()))
        #: what every actor of the set is: one kind, one architecture, one pair of spaces (saved once)
        self.kind, self.actor_kwargs = _actor_kind(first, first_task), _actor_kwargs(first)
        self.observation_space, self.action_space = first.observation_space, first.action_space
        for task, actor in actors.items():
            same = (_actor_kind(actor, task), _actor_kwargs(actor)) == (self.kind, self.actor_kwargs) and (
                actor.observation_space,
                actor.action_space,
            ) == (self.observation_space, self.action_space)
            if not same:
                raise ValueError(f"task {task!r}'s actor is not built as task {first_task!r}'s: a set shares one architecture")
            actor.set_training_mode(False)
        self.actors = dict(actors)
        self.num_timesteps = {task: int((num_timesteps or {}).get(task, 0)) for task in self.actors}
        self.info = dict(info or {})

    @property
    def tasks(self) -> tuple[str, ...]:
        return tuple(self.actors)

    @staticmethod
    def saved_in(path: str | Path) -> bool:
        """Whether the folder ``path`` holds a set saved by :meth:`save` (its description file, at least)."""
        return (Path(path) / DESCRIPTION_FILE).is_file()

    @classmethod
    def from_model(cls, model, info: dict[str, Any] | None = None) -> TaskPolicies:
        """The task policies of a multi-task learner (:class:`~sb3_safe.MultiTaskSafeSAC`), copied: training the
        learner on afterwards leaves them as they are. An async learner's latest weights are taken first."""
        model.sync_from_learner_process()
        actors = {}
        for task, learner in model.learners.items():
            actor = learner.actor
            copy = _make_actor(_actor_kind(actor, task), actor.observation_space, actor.action_space, _actor_kwargs(actor))
            copy.load_state_dict(actor.state_dict())
            actors[task] = copy
        return cls(actors, {task: learner.num_timesteps for task, learner in model.learners.items()}, info)

    def predict(self, observation: np.ndarray, task: str, deterministic: bool = True, **kwargs: Any):
        """The action of ``task``'s policy (see SB3's ``predict``)."""
        if task not in self.actors:
            raise ValueError(f"unknown task {task!r}; this set has {self.tasks}")
        return self.actors[task].predict(observation, deterministic=deterministic, **kwargs)

    # --- Save and load ---------------------------------------------------------------------------------------------

    def save(self, path: str | Path) -> None:
        """Write ``policies.json`` and ``policies.pt`` to the folder ``path`` (made if missing)."""
        path = Path(path)
        path.mkdir(parents=True, exist_ok=True)
        description = dict(
            format=FORMAT,
            tasks=list(self.tasks),
            actor=self.kind,
            actor_kwargs=self.actor_kwargs,
            num_timesteps=self.num_timesteps,
            info=self.info,
        )
        weights = dict(
            format=FORMAT,
            observation_low=th.as_tensor(self.observation_space.low),
            observation_high=th.as_tensor(self.observation_space.high),
            action_low=th.as_tensor(self.action_space.low),
            action_high=th.as_tensor(self.action_space.high),
            actors={task: actor.state_dict() for task, actor in self.actors.items()},
        )
        th.save(weights, path / WEIGHTS_FILE)
        (path / DESCRIPTION_FILE).write_text(json.dumps(description, indent=2) + "\n")

    @classmethod
    def load(cls, path: str | Path, env=None, device: str = "cpu") -> TaskPolicies:
        """Load a set saved by :meth:`save`.

        :param env: an env (or SB3 VecEnv) to act on: its observation and action spaces must be the set's
        :raises FileNotFoundError: if ``path`` holds no saved set
        :raises ValueError: if the files are not a set this version reads, or ``env``'s spaces are not the set's
        """
        path = Path(path)
        description_file, weights_file = path / DESCRIPTION_FILE, path / WEIGHTS_FILE
        for file in (description_file, weights_file):
            if not file.is_file():
                raise FileNotFoundError(f"{file} not found: {path} holds no saved task policies")
        try:
            description = json.loads(description_file.read_text())
            # Tensors and containers only: a file that holds any other object is refused, and none of its code runs.
            weights = th.load(weights_file, map_location=device, weights_only=True)
            version, kind = int(description["format"]), description["actor"]
            tasks, kwargs = list(description["tasks"]), dict(description["actor_kwargs"])
            if version > FORMAT or weights.get("format") != version:
                raise ValueError(f"{path} holds task policies of format {version}; this version reads up to {FORMAT}")
            observation_space = spaces.Box(weights["observation_low"].numpy(), weights["observation_high"].numpy())
            action_space = spaces.Box(weights["action_low"].numpy(), weights["action_high"].numpy())
        except (
            OSError,
            EOFError,
            ValueError,
            KeyError,
            TypeError,
            AttributeError,
            RuntimeError,
            pickle.UnpicklingError,
        ) as error:
            raise ValueError(f"{path} does not hold task policies this version reads: {error}") from error
        if kind not in ACTOR_CLASSES:
            raise ValueError(f"{description_file}: unknown actor {kind!r}; known: {sorted(ACTOR_CLASSES)}")
        if env is not None:
            _check_spaces(env, observation_space, action_space, path)
        actors = {}
        for task in tasks:
            actor = _make_actor(kind, observation_space, action_space, kwargs)
            try:
                actor.load_state_dict(weights["actors"][task])
            except (KeyError, RuntimeError) as error:
                raise ValueError(f"{weights_file}: the weights of task {task!r} do not fit its actor: {error}") from error
            actors[task] = actor.to(device)
        return cls(actors, description.get("num_timesteps"), description.get("info"))


def _actor_kind(actor: BasePolicy, task: str) -> str:
    for kind, actor_class in ACTOR_CLASSES.items():
        if type(actor) is actor_class:
            if not isinstance(actor.features_extractor, FlattenExtractor):
                raise ValueError(
                    f"task {task!r}: only SB3's default FlattenExtractor is supported, got {type(actor.features_extractor)}"
                )
            return kind
    raise ValueError(f"task {task!r}: a {type(actor).__name__} actor cannot be saved as a task policy; supported: SAC, TD3")


def _actor_kwargs(actor: BasePolicy) -> dict[str, Any]:
    """The actor's constructor parameters as JSON: its architecture without the spaces and features extractor."""
    kwargs = actor._get_constructor_parameters()  # noqa: SLF001 (SB3's own record of how the actor was built)
    for name in ("observation_space", "action_space", "features_extractor"):
        kwargs.pop(name, None)
    activation = kwargs["activation_fn"]
    if getattr(th.nn, activation.__name__, None) is not activation:
        raise ValueError(f"only torch.nn activations can be saved, got {activation}")
    kwargs["activation_fn"] = activation.__name__
    kwargs["net_arch"] = [int(width) for width in kwargs["net_arch"]]
    return kwargs


def _make_actor(kind: str, observation_space: spaces.Box, action_space: spaces.Box, kwargs: dict[str, Any]) -> BasePolicy:
    kwargs = dict(kwargs, activation_fn=getattr(th.nn, kwargs["activation_fn"]))
    extractor = FlattenExtractor(observation_space)
    kwargs["features_dim"] = extractor.features_dim
    try:
        return ACTOR_CLASSES[kind](observation_space, action_space, features_extractor=extractor, **kwargs)
    except TypeError as error:
        raise ValueError(f"the saved {kind} actor settings {sorted(kwargs)} do not build an actor: {error}") from error


def _check_spaces(env, observation_space: spaces.Box, action_space: spaces.Box, path: Path) -> None:
    for name, saved in (("observation", observation_space), ("action", action_space)):
        space = getattr(env, f"{name}_space")
        same = (
            isinstance(space, spaces.Box)
            and space.shape == saved.shape
            and np.array_equal(space.low, saved.low)
            and np.array_equal(space.high, saved.high)
        )
        if not same:
            raise ValueError(f"the env's {name} space {space} is not the one the policies in {path} act on: {saved}")
