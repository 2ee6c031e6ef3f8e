"""Run the agents x seeds of an experiment in local processes or on a cluster, resumably, and report them.

Layout of ``out`` (one folder per run)::

    <out>/<agent-slug>/seed_<s>/config.json        agent, hyperparameters and their source, budget
    <out>/<agent-slug>/seed_<s>/train.monitor.csv  SB3 Monitor CSV
    <out>/<agent-slug>/seed_<s>/model.zip          the trained model
    <out>/<agent-slug>/seed_<s>/done.json          completion marker (written last, atomically) + results
    <out>/learning_curves.png, summary.md, summary.json

A run folder without ``done.json`` is a crashed or interrupted run: it continues from its last checkpoint
(``<run>/checkpoints/``, every tenth of the budget by default, :mod:`sb3_pointcloud.common.checkpoints`)
and ends with the bits of a run never interrupted; one without a checkpoint is deleted and redone from
scratch. Finished runs are never redone (delete their folder to redo them). Where the runs run is a
:class:`Launcher`: local processes (:class:`ProcessLauncher`, ``--jobs``) or a cluster engine
(:class:`sb3_pointcloud.experiments.cluster.SubmititLauncher`, ``--cluster slurm``).

Paper: "On the Efficacy of 3D Point Cloud Reinforcement Learning", https://arxiv.org/abs/2306.06799
"""

from __future__ import annotations

import importlib
import json
import multiprocessing as mp
import os
import re
import shutil
import time
import traceback
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from sb3_pointcloud.common.checkpoints import default_checkpoint_every
from sb3_pointcloud.common.reference_policies import ZERO_ACTION_REFERENCE, RandomPolicy, ZeroActionPolicy
from sb3_pointcloud.experiments.hyperparams import DEFAULT_ZOO_DIR, SETTING_KEYS, agent_hyperparams
from sb3_pointcloud.experiments.schema import AgentConfig, ExperimentConfig
from sb3_pointcloud.registry import make_env

DONE = "done.json"
MONITOR = "train.monitor.csv"


def slug(label: str) -> str:
    """Folder name of an agent label (``"SAC RGB-D"`` -> ``"sac-rgb-d"``)."""
    return re.sub(r"[^a-z0-9]+", "-", label.lower()).strip("-")


def run_dir(out: str | os.PathLike, agent: AgentConfig, seed: int) -> Path:
    return Path(out) / slug(agent.label) / f"seed_{seed}"


def is_done(path: str | os.PathLike) -> bool:
    return (Path(path) / DONE).exists()


def read_done(path: str | os.PathLike) -> dict[str, Any]:
    return json.loads((Path(path) / DONE).read_text())


def _write_json(path: Path, data: Any) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(data, indent=2, default=str))
    os.replace(tmp, path)  # atomic: a marker is either absent or complete


def get_algo(name: str) -> Any:
    """Algorithm class by zoo name: ``"drq"`` / ``"drq_pc"`` (DrQ), ``"sac"`` or any RL Zoo algorithm."""
    if name.lower() in ("drq", "drq_pc"):
        from sb3_pointcloud.drq import DrQ

        return DrQ
    from rl_zoo3.utils import ALGOS

    return ALGOS[name.lower()]


#: First seed of the evaluation episodes (training episodes use the run's seed)
EVAL_SEED = 10_000


def evaluate(
    model: Any, env: gym.Env, episodes: int, seed: int = EVAL_SEED, info_keywords: Sequence[str] = ()
) -> dict[str, float]:
    """Deterministic returns (and the mean of ``info_keywords`` at episode end) over ``episodes`` episodes."""
    returns, infos = [], {k: [] for k in info_keywords}  # type: ignore[var-annotated]
    for episode in range(episodes):
        obs, _ = env.reset(seed=seed + episode)
        done, total = False, 0.0
        while not done:
            action, _ = model.predict(obs, deterministic=True)
            obs, reward, terminated, truncated, info = env.step(action)
            total += float(reward)
            done = terminated or truncated
        returns.append(total)
        for k in info_keywords:
            if k in info:
                infos[k].append(float(info[k]))
    out = {"eval_return": float(np.mean(returns)), "eval_return_std": float(np.std(returns))}
    out.update({f"eval_{k}": float(np.mean(v)) for k, v in infos.items() if v})
    return out


def random_reference(exp: ExperimentConfig, out: Path) -> dict[str, float]:
    """Mean returns of a random policy and of doing nothing (the zero action, where the action space holds
    it) on ``exp.extra["reference_env"]``, plus those of ``exp.extra["reference_returns"]`` if given (cached
    in ``reference.json``; a cache without the do-nothing reference is computed again)."""
    env_id = exp.extra.get("reference_env")
    if not env_id:
        return {}
    cache = out / "reference.json"
    if cache.exists():
        cached = json.loads(cache.read_text())
        if any(name.startswith(ZERO_ACTION_REFERENCE) for name in cached):
            return cached
    env = make_env(env_id, exp.extra.get("reference_env_kwargs"))
    episodes = int(exp.extra.get("reference_episodes", 1000))
    result = evaluate(RandomPolicy(env), env, episodes, info_keywords=exp.info_keywords)
    ref = {f"random policy ({episodes} episodes)": result["eval_return"]}
    try:
        zero = ZeroActionPolicy(env)
    except ValueError:  # no zero action (a discrete action space): the random policy alone
        zero = None
    if zero is not None:
        result = evaluate(zero, env, episodes, info_keywords=exp.info_keywords)
        ref[f"{ZERO_ACTION_REFERENCE} ({episodes} episodes)"] = result["eval_return"]
    env.close()
    if "reference_returns" in exp.extra:  # "module:function" giving more references, {name: mean return}
        module, function = exp.extra["reference_returns"].split(":")
        ref.update(getattr(importlib.import_module(module), function)())
    _write_json(cache, ref)
    return ref


def final_training_return(monitor: str | os.PathLike, window: float) -> float:
    """Mean return of the last ``window`` fraction of the training episodes."""
    from sb3_pointcloud.common.plotting import load_monitor

    _, returns = load_monitor(monitor)
    if len(returns) == 0:
        return float("nan")
    n = max(1, round(len(returns) * window))
    return float(np.mean(returns[-n:]))


@dataclass
class RunSpec:
    """Everything a worker process needs for one run (picklable)."""

    agent: AgentConfig
    seed: int
    timesteps: int
    path: str
    zoo_dir: str
    eval_episodes: int = 0
    eval_every: float = 0.0
    final_window: float = 0.1
    info_keywords: tuple[str, ...] = ()
    threads: int = 1
    device: str = "cpu"
    #: agent steps between checkpoints (``None``: a tenth of the budget; 0: none)
    checkpoint_every: int | None = None
    #: gradient updates between two encoder diagnostics (:mod:`sb3_pointcloud.common.diagnostics`, written
    #: to ``<run>/diagnostics.jsonl``; 0: none)
    diagnostics_every: int = 0

    def config(self) -> dict[str, Any]:
        return dict(agent=self.agent.to_dict(), seed=self.seed, timesteps=self.timesteps)

    def checkpoint_period(self) -> int:
        """Agent steps between checkpoints (0: none)."""
        if self.checkpoint_every is None:
            return default_checkpoint_every(self.timesteps)
        return max(0, self.checkpoint_every)


def encoder_precision(model: Any) -> str:
    """``"bf16"`` where one of the policy's encoders ran under bf16 autocast (asked for, or what
    ``mixed_precision="auto"`` picked on this machine), else ``"fp32"``: recorded in ``done.json``, since the
    same config runs in different precisions on different CPUs."""
    ran = {getattr(module, "mixed_precision", None) for module in model.policy.modules()}
    return "bf16" if "bf16" in ran else "fp32"


def execute(spec: RunSpec) -> dict[str, Any]:
    """Train one agent for one seed into ``spec.path``, evaluate it and write ``done.json``.

    A finished run (its ``done.json`` written) is never redone or wiped: its result is returned. That is the
    case of a job that an engine requeues or repeats after the run had finished (e.g. preempted while it
    exited). A partial run with a checkpoint (:mod:`sb3_pointcloud.common.checkpoints`) continues from it
    and ends as if never interrupted; one without a checkpoint starts over. A checkpoint of another config
    is refused (:class:`~sb3_pointcloud.common.checkpoints.CheckpointError`), never mixed in.
    """
    import torch as th
    from stable_baselines3.common.callbacks import CallbackList, EvalCallback
    from stable_baselines3.common.monitor import Monitor

    from sb3_pointcloud.common.checkpoints import CheckpointCallback, ResumableEnv, RunCheckpoint

    path = Path(spec.path)
    if is_done(path):
        return read_done(path)
    th.set_num_threads(spec.threads)
    hp, settings, source = agent_hyperparams(spec.agent, spec.zoo_dir)
    config = {**spec.config(), "hyperparams": hp, "hyperparams_source": source}
    checkpoint = RunCheckpoint(path, config)
    found = checkpoint.latest() if path.exists() else None
    resumed_from: list[int] = []
    if found is None:
        if path.exists():
            shutil.rmtree(path)  # a partial run without a checkpoint: start over
        path.mkdir(parents=True)
        _write_json(path / "config.json", config)
    else:
        folder, manifest = found
        previous = _stored_config(path)
        resumed_from = [*previous.get("resumed_from", []), manifest["step"]]
        _write_json(path / "config.json", {**config, "resumed_from": resumed_from})
        RunCheckpoint.truncate_monitor(folder, path / MONITOR)
        print(f"[{run_name(spec)}] resuming from the checkpoint at step {manifest['step']}: {folder}")

    def make() -> gym.Env:
        return make_env(spec.agent.env_id, settings["env_kwargs"], settings["env_wrapper"])

    monitor = Monitor(
        make(), str(path / "train"), info_keywords=spec.info_keywords, override_existing=not found
    )
    env = ResumableEnv(monitor)
    algo = get_algo(spec.agent.algo)
    policy = hp.pop("policy", "MlpPolicy")
    eval_callback, eval_env = None, None  # type: tuple[Any, gym.Env | None]
    if spec.eval_every > 0 and spec.eval_episodes > 0:
        eval_env = Monitor(make())
        eval_env.reset(seed=EVAL_SEED)
        eval_callback = EvalCallback(
            algo._wrap_env(eval_env, verbose=0),  # as the training env (VecTransposeImage for images)
            n_eval_episodes=spec.eval_episodes,
            eval_freq=max(1, round(spec.timesteps * spec.eval_every)),
            log_path=str(path),  # evaluations.npz: timesteps, results (episode returns), ep_lengths
            deterministic=True,
            verbose=0,
        )
    if found is None:
        model = algo(policy, env, seed=spec.seed, device=spec.device, verbose=0, **hp)
    else:
        model = checkpoint.resume(algo, found[0], env, eval_callback, monitor, device=spec.device)
    callbacks = [] if eval_callback is None else [eval_callback]
    if spec.diagnostics_every > 0:
        from sb3_pointcloud.common.diagnostics import EncoderDiagnosticsCallback

        callbacks.append(EncoderDiagnosticsCallback(spec.diagnostics_every, log_path=path))
    every = spec.checkpoint_period()
    if every > 0:
        callbacks.append(CheckpointCallback(checkpoint, every, eval_callback, monitor))
    start = time.perf_counter()
    model.learn(
        spec.timesteps - model.num_timesteps, callback=CallbackList(callbacks), reset_num_timesteps=not found
    )
    wall = time.perf_counter() - start
    model.save(path / "model.zip")
    env.close()

    result: dict[str, Any] = dict(
        label=spec.agent.label,
        seed=spec.seed,
        timesteps=spec.timesteps,
        wall_s=wall,
        steps_per_s=(spec.timesteps - (resumed_from[-1] if resumed_from else 0)) / wall,
        final_train_return=final_training_return(path / MONITOR, spec.final_window),
        hyperparams_source=source,
        encoder_precision=encoder_precision(model),
    )
    if resumed_from:
        result["resumed_from"] = resumed_from  # wall_s and steps_per_s: the last part of the run alone
    if spec.eval_episodes > 0:
        last = periodic_evaluations(path)
        if last is not None and last["timesteps"][-1] == spec.timesteps and not spec.info_keywords:
            # the last periodic evaluation was at the end of training: the same deterministic policy
            result.update(eval_return=float(last["mean"][-1]), eval_return_std=float(last["std"][-1]))
        else:
            env_ = eval_env or make()
            result.update(evaluate(model, env_, spec.eval_episodes, info_keywords=spec.info_keywords))
            env_.close()
    if eval_env is not None:
        eval_env.close()
    _write_json(path / DONE, result)
    checkpoint.clear()  # a finished run needs none
    return result


def periodic_evaluations(path: str | os.PathLike) -> dict[str, np.ndarray] | None:
    """The evaluations during training of a run (``evaluations.npz`` of SB3's ``EvalCallback``): agent
    ``timesteps`` and the ``mean`` / ``std`` of the episode returns at each (``None``: there were none)."""
    file = Path(path) / "evaluations.npz"
    if not file.exists():
        return None
    with np.load(file) as data:
        results = np.asarray(data["results"], dtype=float).reshape(len(data["timesteps"]), -1)
        return dict(timesteps=np.asarray(data["timesteps"]), mean=results.mean(1), std=results.std(1))


def same_hyperparams(spec: RunSpec, config: dict[str, Any]) -> bool:
    """Whether a run's stored ``config.json`` resolved the same hyperparameters as ``spec`` does now: the
    agent config can be unchanged while its zoo entry changed (a new default). A config written before the
    hyperparameters were stored counts as the same."""
    if "hyperparams" not in config:
        return True
    hp, _, _ = agent_hyperparams(spec.agent, spec.zoo_dir)
    return json.loads(json.dumps(hp, default=str)) == config["hyperparams"]


def same_run(spec: RunSpec, config: dict[str, Any]) -> bool:
    """Whether a stored run's ``config.json`` is the run ``spec`` describes: the same budget and resolved
    hyperparameters (:func:`same_hyperparams`), and the same agent config, or one that differs only in
    overrides of model hyperparameters (e.g. a run of ``--hp`` values that its zoo entry now holds, as
    the stored hyperparameters show)."""
    agent, stored = spec.config()["agent"], config.get("agent")
    if not isinstance(stored, dict) or config.get("timesteps") != spec.timesteps:
        return False
    if not same_hyperparams(spec, config):
        return False
    if stored == agent:
        return True
    if "hyperparams" not in config:  # written before the resolved hyperparameters were stored
        return False

    def without_overrides(a: dict[str, Any]) -> dict[str, Any]:
        return {k: v for k, v in a.items() if k != "overrides"}

    def setting_overrides(a: dict[str, Any]) -> dict[str, Any]:
        return {k: v for k, v in (a.get("overrides") or {}).items() if k in SETTING_KEYS}

    return without_overrides(stored) == without_overrides(agent) and setting_overrides(
        stored
    ) == setting_overrides(agent)


def _stored_config(path: Path) -> dict[str, Any]:
    """A run folder's ``config.json`` (``{}`` where it has none)."""
    file = path / "config.json"
    return json.loads(file.read_text()) if file.exists() else {}


def _reuse(spec: RunSpec, reuse_dirs: Sequence[str | os.PathLike]) -> bool:
    """Copy a finished run with the same agent config, budget and resolved hyperparameters from another
    experiment's folder."""
    for d in reuse_dirs:
        src = run_dir(d, spec.agent, spec.seed)
        if is_done(src) and same_run(spec, _stored_config(src)):  # a run without config.json is not
            dst = Path(spec.path)
            if dst.exists():
                shutil.rmtree(dst)
            shutil.copytree(src, dst)
            return True
    return False


#: ``finished(spec, result, error)``: a launcher's report of one run (``error``: a traceback or message).
Finished = Callable[[RunSpec, dict[str, Any] | None, str | None], None]


def run_name(spec: RunSpec) -> str:
    """``"<agent label> seed <s>"``, the name of a run in logs and in :func:`run_experiment`'s status."""
    return f"{spec.agent.label} seed {spec.seed}"


def omp_threads() -> int | None:
    """``OMP_NUM_THREADS`` as a positive int, ``None`` where it is unset or not a positive integer."""
    value = os.environ.get("OMP_NUM_THREADS", "")
    return int(value) if value.isdigit() and int(value) > 0 else None


class Launcher:
    """Where :func:`run_experiment` runs its runs: a strategy object.

    :func:`run_experiment` keeps the plan (seed-major order, finished runs skipped, identical runs reused,
    partial runs continued from their checkpoint or redone from scratch by :func:`execute`, which writes
    ``done.json`` atomically, the summary once every run is over); a launcher only executes the runs it is
    given and reports each one.
    """

    def threads_per_run(self) -> int:
        """Torch threads of one run."""
        return 1

    def launch(self, specs: Sequence[RunSpec], out: Path, finished: Finished) -> None:
        """Execute ``specs`` (in this order where the engine keeps an order), call ``finished`` once per run.

        :param specs: the runs to do, seed-major.
        :param out: the experiment's output folder (for the launcher's own records).
        :param finished: called with ``(spec, result, None)`` or ``(spec, None, error)``.
        """
        raise NotImplementedError


class ProcessLauncher(Launcher):
    """Runs in local processes: ``jobs`` at a time, a fresh spawned process per run (``jobs=1``: this one).

    :param jobs: parallel processes (default ``min(2, cpu count)``).
    """

    def __init__(self, jobs: int | None = None):
        self.jobs = min(2, os.cpu_count() or 1) if jobs is None else max(1, jobs)

    def threads_per_run(self) -> int:
        """The CPUs shared out over the jobs, capped by an explicit ``OMP_NUM_THREADS``: two launchers
        side by side (``--jobs 1`` each, ``OMP_NUM_THREADS=1``) must not both take every core."""
        threads = max(1, (os.cpu_count() or 1) // self.jobs)
        cap = omp_threads()
        return threads if cap is None else min(threads, cap)

    def launch(self, specs: Sequence[RunSpec], out: Path, finished: Finished) -> None:
        if self.jobs == 1 or len(specs) <= 1:
            for spec in specs:
                try:
                    finished(spec, execute(spec), None)
                except Exception:
                    finished(spec, None, traceback.format_exc())
            return
        # a fresh process per run: no GL context, thread setting or memory carried over between runs
        with ProcessPoolExecutor(
            max_workers=self.jobs, mp_context=mp.get_context("spawn"), max_tasks_per_child=1
        ) as pool:
            futures = {pool.submit(execute, spec): spec for spec in specs}
            for future in as_completed(futures):
                try:
                    finished(futures[future], future.result(), None)
                except Exception:
                    finished(futures[future], None, traceback.format_exc())


def plan_runs(
    exp: ExperimentConfig,
    out: str | os.PathLike,
    seeds: int,
    timesteps: int | None = None,
    zoo_dir: str | os.PathLike = DEFAULT_ZOO_DIR,
    threads: int = 1,
    device: str = "cpu",
    first_seed: int = 0,
    checkpoint_every: int | None = None,
    diagnostics_every: int = 0,
) -> list[RunSpec]:
    """Every agent x seed (``first_seed .. seeds - 1``) of ``exp`` as a :class:`RunSpec`, seed-major (all
    agents' first seed first)."""
    return [
        RunSpec(
            agent=agent,
            seed=seed,
            timesteps=timesteps or agent.timesteps or exp.timesteps,
            path=str(run_dir(out, agent, seed)),
            zoo_dir=str(zoo_dir),
            eval_episodes=exp.eval_episodes,
            eval_every=exp.eval_every,
            final_window=exp.final_window,
            info_keywords=tuple(exp.info_keywords),
            threads=threads,
            device=device,
            checkpoint_every=checkpoint_every,
            diagnostics_every=diagnostics_every,
        )
        for seed in range(first_seed, seeds)
        for agent in exp.agents
    ]


def run_experiment(
    exp: ExperimentConfig,
    out: str | os.PathLike,
    seeds: int | None = None,
    timesteps: int | None = None,
    jobs: int | None = None,
    zoo_dir: str | os.PathLike = DEFAULT_ZOO_DIR,
    reuse: Sequence[str | os.PathLike] = (),
    device: str = "cpu",
    log: Callable[[str], None] = print,
    launcher: Launcher | None = None,
    summary_agents: Sequence[AgentConfig] | None = None,
    first_seed: int = 0,
    checkpoint_every: int | None = None,
    diagnostics_every: int = 0,
    train: bool = True,
) -> dict[str, Any]:
    """Run (or resume) every agent x seed of ``exp`` and write the learning curves and summary.

    Runs are ordered seed-major (all agents' seed 0 first), so an interrupted experiment has balanced seeds.

    :param exp: the experiment.
    :param out: output folder.
    :param seeds: number of seeds (default ``exp.seeds``), seeds are ``0 .. seeds - 1``.
    :param timesteps: budget of every run (default: the agent's ``timesteps``, else ``exp.timesteps``).
    :param jobs: parallel processes of the default :class:`ProcessLauncher` (default ``min(2, cpu count)``);
        1 runs in this process. Ignored when ``launcher`` is given.
    :param zoo_dir: folder of the zoo hyperparameter files.
    :param reuse: other experiments' output folders whose finished identical runs are copied.
    :param device: torch device of the models.
    :param log: progress messages.
    :param launcher: where the runs run (default: ``ProcessLauncher(jobs)``), e.g. a
        :class:`~sb3_pointcloud.experiments.cluster.SubmititLauncher` on Slurm.
    :param summary_agents: the experiment's whole agent list when ``exp`` holds a subset of it (``--agents``):
        the summary then also covers the other agents with finished runs in ``out`` (see
        :func:`with_finished_agents`), so a grid run in parts keeps one summary.
    :param first_seed: run only seeds ``first_seed .. seeds - 1`` (the lower ones ran elsewhere, or are to
        run elsewhere); the summary still covers every finished seed below ``seeds``.
    :param checkpoint_every: agent steps between the checkpoints of each run (default: a tenth of its
        budget; 0: none). A partial run with a checkpoint continues from it (:func:`execute`).
    :param diagnostics_every: gradient updates between the encoder diagnostics of each run (0: none).
    :param train: ``False``: train nothing, only gather the finished and reused runs into ``out`` (a
        results folder assembled from other experiments' runs); the runs neither has are listed as missing.
    :return: ``{"ran": [...], "skipped": [...], "reused": [...], "failed": [...], "missing": [...],
        "summary": ...}``.
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    seeds = exp.seeds if seeds is None else seeds
    launcher = ProcessLauncher(jobs) if launcher is None else launcher
    threads = launcher.threads_per_run()
    if not 0 <= first_seed < seeds:
        raise ValueError(f"first_seed must be in [0, seeds = {seeds}), got {first_seed}")
    specs = plan_runs(
        exp, out, seeds, timesteps, zoo_dir, threads, device, first_seed, checkpoint_every, diagnostics_every
    )
    status: dict[str, list[str]] = {"ran": [], "skipped": [], "reused": [], "failed": [], "missing": []}
    todo = []
    for spec in specs:
        name = run_name(spec)
        if is_done(spec.path):
            done = read_done(spec.path)
            if done.get("timesteps") != spec.timesteps:
                log(f"note: {name} finished with {done.get('timesteps')} steps (not {spec.timesteps}); kept")
            if not same_hyperparams(spec, _stored_config(Path(spec.path))):
                log(
                    f"note: {name} finished with other hyperparameters than its zoo entry gives now (see its "
                    "config.json); kept: delete its folder to train it again"
                )
            status["skipped"].append(name)
        elif _reuse(spec, reuse):
            status["reused"].append(name)
        elif not train:
            status["missing"].append(name)
        else:
            todo.append(spec)
    if status["missing"]:
        log(f"not trained (train=False), in no --reuse folder: {', '.join(status['missing'])}")
    log(
        f"[{exp.name}] {len(todo)} runs to do, {len(status['skipped'])} done, "
        f"{len(status['reused'])} reused; {threads} torch thread(s) per run"
    )
    os.environ.setdefault("OMP_NUM_THREADS", str(threads))
    start = time.perf_counter()

    def finished(spec: RunSpec, result: dict[str, Any] | None, error: str | None) -> None:
        name = run_name(spec)
        if error is not None:
            status["failed"].append(name)
            log(f"  FAILED {name}:\n{error}")
        else:
            status["ran"].append(name)
            assert result is not None
            extra = f", eval return {result['eval_return']:.2f}" if "eval_return" in result else ""
            log(
                f"  done {name}: {result['wall_s']:.0f} s ({result['steps_per_s']:.1f} steps/s), final train "
                f"return {result['final_train_return']:.2f}{extra} [{time.perf_counter() - start:.0f} s]"
            )

    launcher.launch(todo, out, finished)
    if summary_agents is not None:
        exp = with_finished_agents(exp, summary_agents, out, seeds)
    summary = summarize(exp, out, seeds)
    return {**status, "summary": summary}


def with_finished_agents(
    exp: ExperimentConfig, all_agents: Sequence[AgentConfig], out: str | os.PathLike, seeds: int
) -> ExperimentConfig:
    """``exp`` with, in the order of ``all_agents``, its own agents and every other agent of ``all_agents``
    that has finished runs in ``out``: the agents a summary of the folder should show."""
    own = {agent.label: agent for agent in exp.agents}
    agents = [
        own.get(agent.label, agent)
        for agent in all_agents
        if agent.label in own or any(is_done(run_dir(out, agent, s)) for s in range(seeds))
    ]
    return replace(exp, agents=agents)


def collect_results(
    exp: ExperimentConfig, out: str | os.PathLike, seeds: int
) -> dict[str, list[dict[str, Any]]]:
    """``done.json`` results of the finished runs, per agent label."""
    results: dict[str, list[dict[str, Any]]] = {}
    for agent in exp.agents:
        runs = [run_dir(out, agent, s) for s in range(seeds)]
        results[agent.label] = [{**read_done(p), "path": str(p)} for p in runs if is_done(p)]
    return results


def _mean_std(values: Sequence[float]) -> str:
    values = [v for v in values if v == v]  # drop NaN
    if not values:
        return "-"
    return f"{np.mean(values):.2f} ± {np.std(values):.2f}"


def summarize(exp: ExperimentConfig, out: str | os.PathLike, seeds: int) -> dict[str, Any]:
    """Write ``learning_curves.png``, ``summary.md`` and ``summary.json`` from the finished runs."""
    from sb3_pointcloud.common.plotting import plot_learning_curves

    out = Path(out)
    results = collect_results(exp, out, seeds)
    # runs restored from committed results keep done.json but no monitor file: in the table, not the figure
    monitors = {label: [Path(r["path"]) / MONITOR for r in rs] for label, rs in results.items()}
    curves = {label: found for label, ms in monitors.items() if (found := [m for m in ms if m.exists()])}
    figure = None
    references = random_reference(exp, out)
    if curves:
        title = f"{exp.name}: mean ± std over seeds" + (" (shortened)" if exp.gpu_sized else "")
        figure = str(
            plot_learning_curves(
                curves,
                out / "learning_curves.png",
                title=title,
                smoothing=exp.smoothing,
                ylabel=exp.ylabel,
                normalize=exp.normalize,
                references=references,
            )
        )
    low, high = exp.normalize or (0.0, 1.0)

    def scale(v: float) -> float:
        return (v - low) / (high - low)

    eval_keys = sorted(
        {
            k
            for rs in results.values()
            for r in rs
            for k in r
            if k.startswith("eval_") and not k.endswith("_std")
        }
    )
    header = [
        "agent",
        "seeds",
        "steps",
        "final train return (last 10% episodes)",
        *eval_keys,
        "steps/s",
        "wall (min)",
    ]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    rows = {}
    for label, rs in results.items():
        if not rs:
            lines.append(f"| {label} | 0 | - |" + " - |" * (len(header) - 3))
            continue
        steps = sorted({r["timesteps"] for r in rs})
        row: dict[str, Any] = {
            "seeds": len(rs),
            "timesteps": steps,
            "final_train_return": [scale(r["final_train_return"]) for r in rs],
            **{k: [scale(r[k]) if k == "eval_return" else r[k] for r in rs if k in r] for k in eval_keys},
            "steps_per_s": [r["steps_per_s"] for r in rs],
            "wall_s": [r["wall_s"] for r in rs],
        }
        rows[label] = row
        cells = [
            label,
            str(len(rs)),
            "/".join(map(str, steps)),
            _mean_std(row["final_train_return"]),
            *(_mean_std(row[k]) for k in eval_keys),
            f"{np.mean(row['steps_per_s']):.1f}",
            f"{np.mean(row['wall_s']) / 60:.1f}",
        ]
        lines.append("| " + " | ".join(cells) + " |")
    norm = f" Returns normalised as (return - {low:g}) / {high - low:g}." if exp.normalize else ""
    for name, value in references.items():
        lines.append(
            f"| {name} | - | - | - | "
            + " | ".join(f"{scale(value):.2f}" if k == "eval_return" else "-" for k in eval_keys)
            + " | - | - |"
        )
    text = (
        f"# {exp.name}\n\n{exp.description}\n\nFinal values: mean ± std over seeds.{norm}\n\n"
        + "\n".join(lines)
        + "\n"
    )
    (out / "summary.md").write_text(text)
    summary = {"experiment": exp.name, "figure": figure, "rows": rows, "references": references}
    _write_json(out / "summary.json", summary)
    return summary
