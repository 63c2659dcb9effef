"""One SafeSAC per task, one robot: the paper's automated multi-task learner (Algorithm 1)."""

from __future__ import annotations

import contextlib
import json
from pathlib import Path
from typing import Any

import numpy as np
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.callbacks import BaseCallback, CallbackList, ConvertCallback, ProgressBarCallback
from stable_baselines3.common.logger import Logger, configure, make_output_format
from stable_baselines3.common.type_aliases import GymEnv, MaybeCallback, TrainFreq, TrainFrequencyUnit
from stable_baselines3.common.vec_env import VecEnv

from sb3_safe.common.async_learning import AsyncLearner, AsyncOptions, check_learning, to_async_options
from sb3_safe.multitask.policies import TaskPolicies
from sb3_safe.safe_sac import SafeSAC


class MultiTaskSafeSAC:
    """
    The paper's multi-task learner: one independent learner per task (no shared actor, critic, replay
    buffer, lambda or alpha) on one physical robot, after *Learning to Walk in the Real World with
    Minimal Human Effort* (Ha et al., CoRL 2020), section "Automated Unattended Learning via Multi-Task RL".

    The env schedules the task at every reset (``MinitaurReal-v0`` with ``tasks=2`` or ``4``) and names it
    in the reset ``info["task"]``. :meth:`learn` hands each episode to that task's learner: SB3's own
    ``collect_rollouts`` takes one control step with its policy and stores the transition in its replay
    buffer, then its ``train`` takes ``gradient_steps`` gradient steps. The other learners do nothing
    meanwhile. Nothing sim-only is used: only the env's API.

    Each control step is one SB3 rollout, so a callback's ``on_rollout_start`` comes after the previous step's
    transition is in its learner's replay buffer and its gradient steps are taken: the point where a checkpoint
    holds everything (SB3's ``on_step`` comes before the transition is stored, ``on_rollout_end`` before training).

    :param policy: the policy of every learner (``"MlpPolicy"``)
    :param env: the scheduled env; wrapped with SB3's ``Monitor`` and ``DummyVecEnv`` like any SB3 env
    :param tasks: the task names (default: the env's ``tasks``)
    :param learner_class: the algorithm of each task (SafeSAC; stock SB3 SAC or TD3 for baselines)
    :param gradient_steps: gradient steps per control step (the paper: 2)
    :param seed: seed of the first learner; the others get ``seed + 1``, ...
    :param verbose: SB3 verbosity
    :param log_dir: folder for SB3's CSV logs: ``<log_dir>/<task>/progress.csv`` per learner (``train/lambda``, ...)
        and ``<log_dir>/progress.csv`` for the set (the callbacks' ``effort/...`` keys, and ``time/total_timesteps``,
        the steps of all learners together); ``None``: no files
    :param learner_kwargs: keyword arguments of every learner (``learning_rate``, ``batch_size``, ...)
    :param learning: ``"lockstep"`` (the default: each control step waits for its learner's ``gradient_steps``
        gradient steps, reproducible) or ``"async"``: one learner process holds every task's learner and trains, chunk
        by chunk, the one with the fewest updates per control step of its own past ``learning_starts`` (so each task
        gets updates in proportion to its data, as in lockstep, and the active task's new data first), while this
        process acts with the latest published actor weights of the scheduled task
        (:mod:`sb3_safe.common.async_learning`). Stock SAC and TD3 learners work too
    :param async_options: the settings of ``"async"`` (:class:`~sb3_safe.common.async_learning.AsyncOptions` or a
        dict of its fields)
    """

    def __init__(
        self,
        policy: str,
        env: GymEnv,
        tasks: tuple[str, ...] | None = None,
        learner_class: type[BaseAlgorithm] = SafeSAC,
        gradient_steps: int = 2,
        seed: int | None = None,
        verbose: int = 0,
        log_dir: str | Path | None = None,
        learner_kwargs: dict[str, Any] | None = None,
        learning: str = "lockstep",
        async_options: AsyncOptions | dict[str, Any] | None = None,
        _init_learners: bool = True,
    ) -> None:
        if not (isinstance(gradient_steps, int) and gradient_steps >= 1):
            raise ValueError(f"gradient_steps must be a positive integer, got {gradient_steps!r}")
        self.learning = check_learning(learning)
        self.async_options = to_async_options(async_options)
        if (learner_kwargs or {}).get("learning", "lockstep") != "lockstep":
            raise ValueError(
                f"the set drives its learners: pass learning= to MultiTaskSafeSAC, not in learner_kwargs, got "
                f"learner_kwargs['learning']={learner_kwargs['learning']!r}"
            )
        self._async: AsyncLearner | None = None
        self.env: VecEnv = BaseAlgorithm._wrap_env(env, verbose)
        if self.env.num_envs != 1:
            raise ValueError(f"one robot: the multi-task learner drives a single env, got {self.env.num_envs}")
        if tasks is None:
            try:
                tasks = self.env.get_attr("tasks")[0]
            except AttributeError:
                spec = self.env.get_attr("spec")[0]
                name = spec.id if spec is not None else type(self.env.get_attr("unwrapped")[0]).__name__
                raise ValueError(
                    f"MultiTaskSafeSAC needs a scheduled env: one with a 'tasks' attribute (the task names, as "
                    f"MinitaurReal-v0 with tasks=2 or 4 has) and the scheduled task in every reset info['task']; "
                    f"{name} has no 'tasks' (pass tasks= for an env that names its task in its reset info)"
                ) from None
        if not tasks:
            raise ValueError("no tasks: make the env with tasks=2 or 4, or pass tasks=")
        self.tasks = tuple(tasks)
        self.policy = policy
        self.learner_class = learner_class
        self.gradient_steps = gradient_steps
        self.seed = seed
        self.verbose = verbose
        self.learner_kwargs = dict(learner_kwargs or {})
        self.log_dir = None if log_dir is None else Path(log_dir)
        self.learners: dict[str, BaseAlgorithm] = {}
        if _init_learners:
            for i, task in enumerate(self.tasks):
                task_seed = None if seed is None else seed + i
                self.learners[task] = learner_class(
                    policy, self.env, seed=task_seed, verbose=verbose, gradient_steps=gradient_steps, **self.learner_kwargs
                )
        self._logger = self._make_logger(self.log_dir)
        self._configure_learner_loggers()
        self._last_obs: np.ndarray | None = None
        self._task: str | None = None

    def _make_logger(self, folder: Path | None) -> Logger:
        formats = ["stdout"] if self.verbose else []
        if folder is None:  # SB3's configure() would make a folder in the temporary directory for nothing
            return Logger(None, [make_output_format(name, "") for name in formats])
        return configure(str(folder), [*formats, "csv"])

    def _configure_learner_loggers(self) -> None:
        # Once per learner, not per learn() call: SB3's CSV writer truncates its file when it is opened.
        if self.log_dir is not None:
            for task, learner in self.learners.items():
                learner.set_logger(self._make_logger(self.log_dir / task))

    # --- What SB3 callbacks expect of a model ---------------------------------------------------------------------

    @property
    def num_timesteps(self) -> int:
        """Control steps taken by all learners together."""
        return sum(learner.num_timesteps for learner in self.learners.values())

    @property
    def logger(self) -> Logger:
        return self._logger

    def set_logger(self, logger: Logger) -> None:
        """The logger of the multi-task level (callbacks write the human-effort counters here)."""
        self._logger = logger

    def get_env(self) -> VecEnv:
        return self.env

    @property
    def current_task(self) -> str | None:
        """The task of the episode under way."""
        return self._task

    # --- Learning --------------------------------------------------------------------------------------------------

    def learn(
        self, total_timesteps: int, callback: MaybeCallback = None, log_interval: int = 4, progress_bar: bool = False
    ) -> MultiTaskSafeSAC:
        """Drive the robot for ``total_timesteps`` control steps, each episode learned by its scheduled task's learner.

        :param total_timesteps: control steps in all (all tasks together), counted from the current ones
        :param callback: SB3 callback(s), called at every control step with the learner's rollout locals
        :param log_interval: each learner dumps its logs every this many of its own episodes
        :param progress_bar: show SB3's progress bar
        """
        try:
            self._learn(total_timesteps, callback, log_interval, progress_bar)
        except BaseException:
            self._stop_learner(quiet=True)
            raise
        self._stop_learner()
        return self

    def _learn(self, total_timesteps: int, callback: MaybeCallback, log_interval: int, progress_bar: bool) -> None:
        total_timesteps += self.num_timesteps
        callback = self._init_callback(callback, progress_bar)
        if self._last_obs is None:
            self._last_obs = self.env.reset()
            self._task = self._scheduled_task()
        for task, learner in self.learners.items():
            learner._last_obs = self._last_obs  # noqa: SLF001 (SB3's rollout state, set as SB3's learn would)
            # reset_num_timesteps=False and a last observation: SB3 sets up the learner without resetting the robot.
            # SB3 adds the learner's own steps to what it is given: each learner's total is the set's (as in an
            # unbroken run), so its progress_remaining and learning-rate schedule do not depend on a resume.
            remaining = total_timesteps - learner.num_timesteps
            learner._setup_learn(remaining, None, reset_num_timesteps=False, tb_log_name=task)  # noqa: SLF001
        if self.learning == "async" and self._async is None:
            self._async = AsyncLearner(list(self.learners.values()), self.async_options)
        slots = {task: index for index, task in enumerate(self.learners)}
        callback.on_training_start(locals(), globals())
        every_step = TrainFreq(1, TrainFrequencyUnit.STEP)
        episodes = 0
        while self.num_timesteps < total_timesteps:
            learner = self.learners[self._task]
            learner._last_obs = self._last_obs  # noqa: SLF001 (the robot's latest observation, whoever acted last)
            if self._async is not None:  # the learner alive, the task's latest weights in its policy
                self._async.before_step(slots[self._task], learner)
            rollout = learner.collect_rollouts(
                self.env,
                callback=callback,
                train_freq=every_step,
                replay_buffer=learner.replay_buffer,
                action_noise=learner.action_noise,
                learning_starts=learner.learning_starts,
                log_interval=log_interval,
            )
            self._last_obs = learner._last_obs  # noqa: SLF001
            if self._async is not None:
                self._async.after_step(slots[self._task], learner)
            if not rollout.continue_training:
                break
            if self._async is None and learner.num_timesteps > learner.learning_starts:
                learner.train(gradient_steps=self.gradient_steps, batch_size=learner.batch_size)
            if rollout.n_episodes:
                self._task = self._scheduled_task()  # the scheduler's choice for the next episode
                episodes += 1
                if log_interval and episodes % log_interval == 0:
                    self._dump_set_logs()  # what callbacks recorded at the set's level
        callback.on_training_end()
        self._dump_learner_logs()
        self._dump_set_logs()

    def _stop_learner(self, quiet: bool = False) -> None:
        """Stop the asynchronous learner, its state taken into the learners first (``quiet``: while an error is on
        its way, which is kept rather than one of the stop's)."""
        learner, self._async = self._async, None
        if learner is None:
            return
        if quiet:
            with contextlib.suppress(Exception):
                learner.close(sync=True)
        else:
            learner.close(sync=True)

    @property
    def learner(self) -> AsyncLearner | None:
        """The running asynchronous learner (``None``: lockstep, or outside :meth:`learn`)."""
        return self._async

    def learner_updates(self, task: str) -> int:
        """The gradient steps ``task``'s learner has taken in all (the learner process's count while it runs)."""
        if task not in self.learners:
            raise ValueError(f"unknown task {task!r}; this learner has {self.tasks}")
        if self._async is None:
            return self.learners[task]._n_updates  # noqa: SLF001
        return self._async.updates(list(self.learners).index(task))

    def _scheduled_task(self) -> str:
        """The task that the env's latest reset scheduled, checked: the env must name one of the learners' tasks."""
        info = self.env.reset_infos[0]
        if "task" not in info:
            raise ValueError(
                f"MultiTaskSafeSAC needs the scheduled task in the env's reset info['task'], as MinitaurReal-v0 "
                f"gives it; this env's reset info lacks it (it has {sorted(info)})"
            )
        if info["task"] not in self.learners:
            raise ValueError(f"the env scheduled task {info['task']!r}; this learner has {self.tasks}")
        return info["task"]

    def dump_logs(self) -> None:
        """Write what is pending in every learner's log and the set's (a checkpoint does, as :meth:`learn` does at
        its end), so that the CSV logs hold the latest values, not those of the last episode some learner ended."""
        self._dump_learner_logs()
        if self._logger.name_to_value:
            self._dump_set_logs()

    def _dump_learner_logs(self) -> None:
        for learner in self.learners.values():
            logger = getattr(learner, "_logger", None)  # SB3 makes it at the first learn() or set_logger()
            if logger is not None and logger.name_to_value and hasattr(learner, "start_time"):
                learner.dump_logs()

    def _dump_set_logs(self) -> None:
        self._logger.record("time/total_timesteps", self.num_timesteps)  # SB3's CSV writer has no step column
        self._logger.dump(step=self.num_timesteps)

    def _init_callback(self, callback: MaybeCallback, progress_bar: bool) -> BaseCallback:
        # As SB3's BaseAlgorithm._init_callback, bound to the multi-task learner.
        if isinstance(callback, list):
            callback = CallbackList(callback)
        if not isinstance(callback, BaseCallback):
            callback = ConvertCallback(callback)
        if progress_bar:
            callback = CallbackList([callback, ProgressBarCallback()])
        callback.init_callback(self)
        return callback

    def predict(self, observation: np.ndarray, task: str, deterministic: bool = True, **kwargs: Any):
        """The action of ``task``'s policy (see SB3's ``predict``)."""
        if task not in self.learners:
            raise ValueError(f"unknown task {task!r}; this learner has {self.tasks}")
        return self.learners[task].predict(observation, deterministic=deterministic, **kwargs)

    # --- Save and load ---------------------------------------------------------------------------------------------

    def sync_from_learner_process(self) -> None:
        """With ``learning="async"``, copy the learner process's networks, optimizers, alpha and lambda into this
        process's learners (which otherwise hold only the actor weights published to it); lockstep: nothing to do."""
        if self._async is not None:
            for index, learner in enumerate(self.learners.values()):
                self._async.sync(index, learner)

    def task_policies(self, info: dict[str, Any] | None = None) -> TaskPolicies:
        """A copy of each task's policy without its critics, optimizers or replay buffer (:class:`TaskPolicies`: a
        few hundred kB per task, to ship or to act with)."""
        return TaskPolicies.from_model(self, info)

    def save(self, path: str | Path, include_replay_buffers: bool = True) -> None:
        """Save every learner (``<task>.zip``), its replay buffer (``<task>_buffer.pkl``) and the set's description
        (``multitask.json``: the tasks, the steps of each learner, whether the replay buffers were saved)."""
        path = Path(path)
        path.mkdir(parents=True, exist_ok=True)
        self.sync_from_learner_process()
        for task, learner in self.learners.items():
            learner.save(path / f"{task}.zip")
            if include_replay_buffers:
                learner.save_replay_buffer(path / f"{task}_buffer.pkl")
        meta = dict(
            tasks=list(self.tasks),
            learner_class=self.learner_class.__name__,
            gradient_steps=self.gradient_steps,
            seed=self.seed,
            num_timesteps={task: learner.num_timesteps for task, learner in self.learners.items()},
            replay_buffers=include_replay_buffers,
            learning=self.learning,
        )
        (path / "multitask.json").write_text(json.dumps(meta, indent=2))

    @classmethod
    def load(
        cls,
        path: str | Path,
        env: GymEnv,
        learner_class: type[BaseAlgorithm] = SafeSAC,
        verbose: int = 0,
        log_dir: str | Path | None = None,
        learning: str | None = None,
        async_options: AsyncOptions | dict[str, Any] | None = None,
    ) -> MultiTaskSafeSAC:
        """Load a saved set onto ``env``, replay buffers included where they were saved.

        :param learning: ``"lockstep"`` or ``"async"`` from now on; ``None``: as it was saved (a set saved before the
            option: lockstep)
        :param async_options: the settings of ``"async"``
        :param log_dir: where to write the SB3 CSV logs from now on (a new folder: SB3's CSV writer starts its files
            afresh); ``None``: no files (:meth:`set_log_dir` later)
        :raises FileNotFoundError: if the set's description, or a replay buffer it says was saved, is missing
        """
        path = Path(path)
        meta_file = path / "multitask.json"
        if not meta_file.exists():
            raise FileNotFoundError(f"{meta_file} not found: not a saved multi-task learner")
        meta = json.loads(meta_file.read_text())
        if meta["learner_class"] != learner_class.__name__:
            raise ValueError(f"{path} holds {meta['learner_class']} learners, not {learner_class.__name__}")
        model = cls(
            "MlpPolicy",
            env,
            tasks=tuple(meta["tasks"]),
            learner_class=learner_class,
            gradient_steps=meta["gradient_steps"],
            seed=meta["seed"],
            verbose=verbose,
            log_dir=log_dir,
            learning=meta.get("learning", "lockstep") if learning is None else learning,
            async_options=async_options,
            _init_learners=False,
        )
        with_buffers = meta.get("replay_buffers")  # None: a set saved before it was recorded; load what is there
        for task in model.tasks:
            buffer = path / f"{task}_buffer.pkl"
            if with_buffers and not buffer.exists():
                raise FileNotFoundError(f"{buffer} not found: {meta_file} says the replay buffers were saved")
        for task in model.tasks:
            model.learners[task] = learner_class.load(path / f"{task}.zip", env=model.env)
            buffer = path / f"{task}_buffer.pkl"
            if with_buffers or (with_buffers is None and buffer.exists()):
                model.learners[task].load_replay_buffer(buffer)
        model._configure_learner_loggers()
        return model

    def set_log_dir(self, log_dir: str | Path | None) -> None:
        """Write the SB3 CSV logs to ``log_dir`` from now on (``<task>/progress.csv`` and ``progress.csv``; SB3's CSV
        writer starts its files afresh: a new folder); ``None``: no files. The loggers before are closed."""
        self.close_logs()
        self.log_dir = None if log_dir is None else Path(log_dir)
        self._logger = self._make_logger(self.log_dir)
        self._configure_learner_loggers()

    def close_logs(self) -> None:
        """Close the CSV files of the set's and the learners' loggers (their pending values are written first)."""
        self.dump_logs()
        for learner in self.learners.values():
            logger = getattr(learner, "_logger", None)
            if logger is not None:
                logger.close()
        self._logger.close()
