"""The Ray backend of ``jaxmec reproduce`` and ``jaxmec sweep`` (``--backend ray``): one Ray task per job.

docs/scaling.md ("Ray") is the user's side; the design:

* **Import.** Ray is optional: it is imported only through :func:`jaxmec.extras.require` when a
  command asks for ``--backend ray`` (:func:`check_backend`, before anything is written), so a missing
  package is a ConfigError naming ``pip install 'jaxmec[ray]'``.
* **Connecting** (:func:`connect`): ``--ray-address`` (default ``$RAY_ADDRESS``) joins that cluster;
  neither given starts a local instance with the machine's cores (and shuts it down afterwards);
  an already initialised Ray (a notebook, the tests) is reused as it is. A given address is first
  probed with a TCP connection (:func:`probe_address`: ``ray.init`` would retry an unreachable one
  for minutes), before anything is written. Ray's own log lines are kept to warnings, and the
  workers' output stays in Ray's log files on their nodes (``log_to_driver=False``): the driver prints
  one line per finished task, not the workers' logs or a lost raylet's.
* **Tasks** (:class:`Task`): a module-level function of jaxmec and its arguments (pickled: a job or a
  group and the paths of the shared output folder). Each task asks Ray for ``num_cpus = devices``,
  the CPU host devices it trains on (1 for every reproduction job and every sweep group: the layout
  of the local worker pool, where W single-device jobs keep W cores as busy as one job sharded over
  W host devices), and runs with ``XLA_FLAGS`` asking XLA for exactly that many host devices (the
  driver's other flags kept). The flags go in the task's ``runtime_env`` ``env_vars``: Ray runs such
  a task in a worker process started with that environment, so they hold before JAX starts there,
  even on a node whose other workers imported JAX long ago (setting them inside the task would come
  too late for a reused worker).
* **Running** (:func:`run_tasks`): tasks are submitted in the caller's order (longest first: Ray
  starts queued tasks of one shape in submission order as CPUs free up); each result is handed to
  ``on_result`` as soon as it arrives (the caller rewrites its job file there, so a killed driver
  loses no finished task). A task that raises is recorded as a failure naming it, the others go on,
  and :class:`TaskFailures` is raised at the end. Ctrl-C cancels the queued tasks and interrupts the
  running ones (Ray delivers SIGINT to them, in the worker's main thread, which is where the
  training loop's :class:`~jaxmec.experiment.guards.StopOnSignal` listens): they write a checkpoint,
  return as interrupted, and are recorded; a second Ctrl-C stops waiting for them. Ray's ``cancel``
  alone loses a race: a task already pushed to a worker that has not begun executing it (a cold worker
  still starting) may miss both the cancellation and the signal and run to its end. So every task runs
  through :func:`run_unless_stopped`, which first asks a stop flag (a zero-CPU Ray actor,
  :class:`StopFlag`, set on Ctrl-C before the cancellations) and returns :class:`NotStarted` at once
  when it is set. The flag lives on the driver's node (a lost worker node cannot take it along); a task
  that cannot reach it runs.
* **Retries.** A task whose worker process or node dies (node lost, out of memory) is retried by Ray on
  the nodes left, up to :data:`MAX_RETRIES` times: it continues from its run folders' checkpoints, as
  a rerun would, so the command still finishes every job; a task that raises is not retried.
"""

from __future__ import annotations

import dataclasses
import logging
import os
import socket
import sys
import time
import warnings
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from typing import Any

from jaxmec import extras
from jaxmec.errors import ConfigError, JaxmecError

#: ``--backend`` choices (``local`` is the default).
BACKENDS: tuple[str, ...] = ("local", "ray")
#: Retries of a task whose worker or node died (a task that raises is never retried).
MAX_RETRIES: int = 3
#: The XLA flag that sets the CPU host-device count.
DEVICE_FLAG: str = "--xla_force_host_platform_device_count"
#: Seconds between checks for Ctrl-C while waiting for tasks.
POLL_S: float = 1.0
#: Seconds to wait for a TCP answer at ``--ray-address`` (``ray.init`` itself retries for minutes).
PROBE_S: float = 5.0


class TaskFailures(JaxmecError):
    """Some tasks raised; every other task's result was recorded (``failures``: ``[(task name, message)]``)."""

    def __init__(self, failures: Sequence[tuple[str, str]], what: str) -> None:
        self.failures = list(failures)
        lines = "; ".join(f"{name}: {msg}" for name, msg in self.failures)
        super().__init__(
            f"--backend ray: {len(self.failures)} {what}(s) failed: {lines}. The other results are recorded; "
            f"rerun the same command to retry the failed one(s) (finished work is kept; the workers' full "
            f"tracebacks are in Ray's logs, e.g. /tmp/ray/session_latest/logs on their node)"
        )


@dataclasses.dataclass(frozen=True)
class Task:
    """One Ray task: ``fn(*args)`` on ``devices`` CPU host devices (``num_cpus = devices``).

    ``fn`` must be a module-level function of an importable module (Ray pickles it by name);
    ``name`` names the task in messages, Ray's logs and its dashboard.
    """

    name: str
    fn: Callable[..., Any]
    args: tuple[Any, ...]
    devices: int = 1
    kwargs: dict[str, Any] = dataclasses.field(default_factory=dict)
    """Keyword arguments of ``fn`` (pickled like ``args``)."""


@dataclasses.dataclass
class Outcome:
    """What :func:`run_tasks` did: ``interrupted`` (Ctrl-C), results recorded, tasks never run, failures."""

    interrupted: bool = False
    recorded: list[str] = dataclasses.field(default_factory=list)
    not_run: list[str] = dataclasses.field(default_factory=list)
    failures: list[tuple[str, str]] = dataclasses.field(default_factory=list)


def check_backend(backend: str, ray_address: str | None = None, workers: int = 1) -> None:
    """Validate ``--backend`` / ``--ray-address`` / ``--workers``; with ``ray``, import it (before anything is
    written, so that a missing package is reported first)."""
    if backend not in BACKENDS:
        raise ConfigError(f"--backend: expected one of {', '.join(BACKENDS)}, got {backend!r}")
    if backend == "local":
        if ray_address:
            raise ConfigError("--ray-address: only meaningful with --backend ray")
        return
    if workers != 1:
        raise ConfigError(
            f"--workers {workers}: with --backend ray, Ray's CPUs decide how many jobs run at once (one CPU "
            f"per job); drop --workers (start Ray with as many CPUs as jobs should run at once)"
        )
    extras.require("ray", "--backend ray")
    address = resolve_address(ray_address)
    if address:
        probe_address(address)


def probe_address(address: str, timeout_s: float = PROBE_S) -> None:
    """ConfigError at once if nothing answers at ``[ray://]HOST:PORT`` (``ray.init`` would retry for minutes)."""
    if address == "auto":
        return
    host, sep, port = address.split("://", 1)[-1].rpartition(":")
    if not sep or not host or not port.isdigit():
        raise ConfigError(
            f"--ray-address / $RAY_ADDRESS {address!r}: expected HOST:PORT (what `ray start --head` "
            f"prints), ray://HOST:PORT (Ray Client) or auto"
        )
    try:
        with socket.create_connection((host, int(port)), timeout=timeout_s):
            pass
    except OSError as exc:
        raise ConfigError(
            f"--ray-address / $RAY_ADDRESS {address}: no Ray cluster answers there ({exc}); start its head node "
            f"with `ray start --head --port {port}`, or give neither for a local Ray instance"
        ) from exc


def host_device_flags(flags: str, devices: int) -> str:
    """``XLA_FLAGS`` ``flags`` with the CPU host-device count set to ``devices`` (other flags kept, in order)."""
    kept = [f for f in flags.split() if not f.startswith(DEVICE_FLAG)]
    return " ".join([*kept, f"{DEVICE_FLAG}={devices}"])


def task_options(task: Task) -> dict[str, Any]:
    """The Ray options of ``task``: ``num_cpus`` from its devices, their ``XLA_FLAGS``, retries, name."""
    flags = host_device_flags(os.environ.get("XLA_FLAGS", ""), task.devices)
    return {
        "num_cpus": task.devices,
        "max_retries": MAX_RETRIES,
        "retry_exceptions": False,
        "name": task.name,
        "runtime_env": {"env_vars": {"XLA_FLAGS": flags}},
    }


def resolve_address(ray_address: str | None) -> str | None:
    """The cluster to join: ``--ray-address``, else ``$RAY_ADDRESS``, else None (a local instance)."""
    return ray_address or os.environ.get("RAY_ADDRESS") or None


@contextmanager
def connect(ray_address: str | None = None) -> Iterator[Any]:
    """``with connect(addr) as ray``: Ray, initialised (module doc); a local instance started here is shut down."""
    ray = extras.require("ray", "--backend ray")
    if ray.is_initialized():
        yield ray
        return
    address = resolve_address(ray_address)
    quiet = {"logging_level": logging.WARNING, "log_to_driver": False}
    try:
        with warnings.catch_warnings():
            # Ray starts its processes with subprocess (fork + exec at once): JAX's fork warning does not apply.
            warnings.filterwarnings("ignore", message=r"os\.fork\(\) was called", category=RuntimeWarning)
            if address:
                ray.init(address=address, **quiet)
            else:
                # "local": a new instance even where `ray start` left a cluster (Ray would join that one).
                ray.init(address="local", num_cpus=os.cpu_count() or 1, include_dashboard=False, **quiet)
    except (ConnectionError, RuntimeError, ValueError) as exc:
        where = f"the Ray cluster at {address}" if address else "a local Ray instance"
        raise ConfigError(
            f"--backend ray: cannot connect to {where} ({exc}); start a cluster with `ray start --head` "
            f"and pass its address (--ray-address or $RAY_ADDRESS), or give neither for a local instance"
        ) from exc
    try:
        yield ray
    finally:
        ray.shutdown()


def describe_cluster(ray: Any) -> str:
    """``"4 CPUs on 2 nodes"`` of the connected cluster."""
    cpus = int(ray.cluster_resources().get("CPU", 0))
    nodes = sum(1 for n in ray.nodes() if n.get("Alive"))
    return f"{cpus} CPU{'s' if cpus != 1 else ''} on {nodes} node{'s' if nodes != 1 else ''}"


def failure_message(ray: Any, exc: BaseException) -> str:
    """One line for a task's exception: the task's own error (not Ray's traceback dump)."""
    cause = exc.cause if isinstance(exc, ray.exceptions.RayTaskError) and exc.cause is not None else exc
    if isinstance(cause, JaxmecError):
        return str(cause)
    text = str(cause).strip().splitlines()
    return f"{type(cause).__name__}: {text[0] if text else ''}".rstrip(": ")


class StopFlag:
    """A flag the driver sets on Ctrl-C and every task reads before it starts (run as a zero-CPU Ray actor)."""

    def __init__(self) -> None:
        self.stopped = False

    def set(self) -> None:
        """Raise the flag."""
        self.stopped = True

    def is_set(self) -> bool:
        """Whether the driver was interrupted."""
        return self.stopped


@dataclasses.dataclass(frozen=True)
class NotStarted:
    """What a task returns when the driver was interrupted before it started."""


def run_unless_stopped(flag: Any, fn: Callable[..., Any], *args: Any, **kwargs: Any) -> Any:
    """``fn(*args, **kwargs)``, or :class:`NotStarted` if ``flag`` (a :class:`StopFlag` actor handle) is set (in a
    worker); a flag that cannot be read (its node is gone) counts as not set."""
    ray = extras.require("ray", "the Ray backend")
    try:
        stopped = ray.get(flag.is_set.remote())
    except ray.exceptions.RayActorError:
        stopped = False
    if stopped:
        return NotStarted()
    return fn(*args, **kwargs)


def stop_flag(ray: Any) -> Any:
    """A :class:`StopFlag` actor on this (the driver's) node."""
    here = ray.util.scheduling_strategies.NodeAffinitySchedulingStrategy(
        ray.get_runtime_context().get_node_id(), soft=False
    )
    return ray.remote(num_cpus=0, scheduling_strategy=here)(StopFlag).remote()


def run_tasks(
    tasks: Sequence[Task],
    on_result: Callable[[Task, Any], None],
    ray_address: str | None = None,
    what: str = "task",
    log: Callable[[str], None] | None = None,
) -> Outcome:
    """Run ``tasks`` on Ray, handing each result to ``on_result(task, result)`` as it arrives.

    Returns the :class:`Outcome`; raises :class:`TaskFailures` at the end if any task raised (after
    every other result was recorded). See the module doc for Ctrl-C and retries.
    """
    log = log or (lambda s: print(s, file=sys.stderr))
    outcome = Outcome()
    if not tasks:
        return outcome
    with connect(ray_address) as ray:
        flag = stop_flag(ray)
        remote = ray.remote(run_unless_stopped)
        refs: dict[Any, Task] = {}
        for task in tasks:
            refs[remote.options(**task_options(task)).remote(flag, task.fn, *task.args, **task.kwargs)] = task
        cpus = "/".join(str(n) for n in sorted({t.devices for t in tasks}))
        log(f"jaxmec: {len(tasks)} {what}(s) queued on Ray ({describe_cluster(ray)}), {cpus} CPU(s) each")

        def collect(ref: Any) -> None:
            task = refs[ref]
            try:
                result = ray.get(ref)
            except ray.exceptions.TaskCancelledError:
                outcome.not_run.append(task.name)
                return
            except (ray.exceptions.RayError, JaxmecError) as exc:
                outcome.failures.append((task.name, failure_message(ray, exc)))
                log(f"jaxmec: {what} {task.name} failed: {outcome.failures[-1][1]}")
                return
            if isinstance(result, NotStarted):
                outcome.not_run.append(task.name)
                return
            on_result(task, result)
            outcome.recorded.append(task.name)

        pending = list(refs)
        try:
            while pending:
                ready, pending = ray.wait(pending, num_returns=1, timeout=POLL_S)
                for ref in ready:
                    collect(ref)
        except KeyboardInterrupt:
            outcome.interrupted = True
            log(
                f"jaxmec: interrupted: cancelling the {what}s not started; the running ones write a checkpoint "
                f"and stop (Ctrl-C again to stop waiting for them)"
            )
            ray.get(flag.set.remote())  # first: a task starting from now on returns at once
            for ref in pending:
                ray.cancel(ref)
            t0 = time.perf_counter()
            for ref in pending:
                collect(ref)
            log(f"jaxmec: {len(pending)} {what}(s) stopped in {time.perf_counter() - t0:.0f} s")
    if outcome.failures:
        raise TaskFailures(outcome.failures, what)
    return outcome
