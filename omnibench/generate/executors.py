"""Executors: who renders the shards of a plan.

* :class:`InProcessExecutor` — ``--workers 1``: this process renders shard after shard.
* :class:`LocalPoolExecutor` — ``--workers N``: N spawned worker processes. Each keeps the scene
  it loaded and is handed the next shard of that scene first, so a scene is loaded once per worker.
  Workers write only temp files (never ``*.parquet``); the main process renames them and updates
  the manifest. Workers die with the main process (``PR_SET_PDEATHSIG`` plus a parent watchdog), so
  ``kill -9`` of the main process leaves nobody writing into the output.
* :class:`RayExecutor` — ``--executor ray``: one Ray task per shard on an existing cluster
  (``--ray-address``) or a local one; tasks return the shard's bytes and the driver writes them, so
  workers need no shared filesystem. The bytes equal the local executors' (same code, same seeds).

``run(tasks, on_group)`` yields a :class:`ShardDone` or :class:`ShardFailed` per shard in completion
order; ``on_group(task_name)`` is called once per rendered group (Ray: at shard completion). The
warnings a shard's build raised (a mesh loader's :class:`~omnibench.scenes.base.MeshWarning`, a
library's) travel with its event as :class:`WorkerWarning` text instead of being printed by the
worker, so the main process decides how and how often to show them.
"""

from __future__ import annotations

import contextlib
import ctypes
import importlib
import multiprocessing as mp
import os
import signal
import threading
import time
import traceback
import warnings
from dataclasses import dataclass
from multiprocessing.connection import wait as mp_wait
from pathlib import Path
from typing import Callable, Iterator, Sequence

from omnibench.generate.shard_builder import SceneCache, ShardTask, WorkerSettings, build_shard
from omnibench.data.writer import ShardInfo, write_temp
from omnibench.errors import DependencyError, FileOperationError, InputError


@dataclass(frozen=True)
class WorkerWarning:
    """A warning raised while a shard was built, as picklable text: ``category`` is
    ``module:QualifiedName`` of its class."""

    category: str
    message: str

    def category_class(self) -> type[Warning]:
        """The warning's class, imported again here; UserWarning when it cannot be."""
        module, _, name = self.category.partition(":")
        try:
            obj = importlib.import_module(module)
            for part in name.split("."):
                obj = getattr(obj, part)
        except (ImportError, AttributeError, ValueError):
            return UserWarning
        return obj if isinstance(obj, type) and issubclass(obj, Warning) else UserWarning


@contextlib.contextmanager
def recording_warnings() -> Iterator[list[WorkerWarning]]:
    """Record, and do not show, every warning raised inside (by any thread: the warnings state is
    process-wide); the yielded list is filled when the block ends, also when it raises."""
    out: list[WorkerWarning] = []
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")  # the main process applies its own filters when it re-issues
        try:
            yield out
        finally:
            out.extend(WorkerWarning(f"{w.category.__module__}:{w.category.__qualname__}", str(w.message))
                       for w in caught)


@dataclass
class ShardDone:
    """A finished shard: its bytes (``data``) or a fsynced temp file (``temp_path``) to commit."""

    task: ShardTask
    info: ShardInfo
    data: bytes | None = None
    temp_path: str | None = None
    warnings: tuple[WorkerWarning, ...] = ()


@dataclass
class ShardFailed:
    task: ShardTask
    error: str
    traceback: str = ""
    warnings: tuple[WorkerWarning, ...] = ()


ShardEvent = ShardDone | ShardFailed
#: The executor names ``--executor`` accepts (classes below).
EXECUTORS = ("local", "ray")
OnGroup = Callable[[str], None]


def _error_text(e: BaseException) -> str:
    return f"{type(e).__name__}: {e}"


def _apply_render_threads(settings: WorkerSettings) -> None:
    """Give each of N workers its share of the cores for the renderer's thread pool (no oversubscription)."""
    if settings.render_threads <= 0:
        return
    from omnibench.render.registry import available_renderers

    entry = available_renderers().get(settings.job.renderer)
    if entry is not None and entry.set_threads is not None:
        try:
            entry.set_threads(int(settings.render_threads))
        except Exception:  # thread count is a performance hint only
            pass


class InProcessExecutor:
    """Render every shard in this process, in plan order."""

    name = "local"

    def __init__(self, settings: WorkerSettings):
        self.settings = settings
        self._cancelled: set[str] = set()

    def cancel_scene(self, scene_id: str) -> None:
        self._cancelled.add(scene_id)

    def run(self, tasks: Sequence[ShardTask], on_group: OnGroup) -> Iterator[ShardEvent]:
        cache = SceneCache(self.settings)
        try:
            for task in tasks:
                if task.scene_id in self._cancelled:
                    continue
                try:
                    with recording_warnings() as caught:
                        data, info = build_shard(cache, task, on_group=lambda: on_group(task.name))
                except Exception as e:
                    cache.close()
                    yield ShardFailed(task, _error_text(e), traceback.format_exc(), warnings=tuple(caught))
                    continue
                yield ShardDone(task, info, data=data, warnings=tuple(caught))
        finally:
            cache.close()

    def close(self) -> None:
        """Nothing to release: shards render in this process and `run` closes its scene cache when it ends."""


# ---------------------------------------------------------------------------------------------
# process pool

_PR_SET_PDEATHSIG = 1


def _die_with_parent(parent_pid: int) -> None:
    """Make this worker die when the main process dies, even by SIGKILL."""
    try:
        libc = ctypes.CDLL("libc.so.6", use_errno=True)
        libc.prctl(_PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)
    except (OSError, AttributeError):  # not Linux: the watchdog below still covers it
        pass
    if os.getppid() != parent_pid:  # the parent died before prctl took effect
        os._exit(1)

    def watchdog():
        while True:
            if os.getppid() != parent_pid:
                os._exit(1)
            time.sleep(0.5)

    threading.Thread(target=watchdog, name="omnibench-parent-watchdog", daemon=True).start()


def _worker_main(conn, settings: WorkerSettings, shards_dir: str, parent_pid: int) -> None:
    """Worker loop: receive a ShardTask (or None to stop), render it to a temp file, report."""
    _die_with_parent(parent_pid)
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is handled by the main process
    _apply_render_threads(settings)
    cache = SceneCache(settings)
    out = Path(shards_dir)
    try:
        while True:
            task = conn.recv()
            if task is None:
                break
            caught: list[WorkerWarning] = []
            try:
                with recording_warnings() as caught:
                    data, info = build_shard(cache, task, on_group=lambda: conn.send(("group", task.name)))
                tmp = write_temp(out / task.name, data)
                del data
                conn.send(("done", task.name, info, str(tmp), tuple(caught)))
            except FileOperationError as e:  # the output folder, not the scene: stops the whole render
                conn.send(("fatal", task.name, (e.path, e.operation, e.errno, str(e)), ""))
            except Exception as e:
                cache.close()
                conn.send(("failed", task.name, _error_text(e), traceback.format_exc(), tuple(caught)))
    except (EOFError, OSError, KeyboardInterrupt):
        pass
    finally:
        cache.close()


class _Worker:
    def __init__(self, ctx, settings, shards_dir):
        parent, child = ctx.Pipe(duplex=True)
        self.conn = parent
        self.proc = ctx.Process(target=_worker_main, args=(child, settings, str(shards_dir), os.getpid()),
                                name="omnibench-render-worker", daemon=True)
        self.proc.start()
        child.close()
        self.task: ShardTask | None = None
        self.scene_id: str | None = None

    def stop(self, timeout: float = 5.0) -> None:
        try:
            self.conn.send(None)
        except (OSError, BrokenPipeError):
            pass
        self.proc.join(timeout)
        if self.proc.is_alive():
            self.proc.kill()
            self.proc.join(timeout)
        self.conn.close()


class LocalPoolExecutor:
    """N spawned worker processes with scene affinity (see the module docstring)."""

    name = "local"

    def __init__(self, settings: WorkerSettings, workers: int, shards_dir: Path):
        if workers < 2:
            raise InputError(f"--workers {workers}: a process pool needs at least 2 workers")
        self.settings = settings
        self.workers = workers
        self.shards_dir = Path(shards_dir)
        self._cancelled: set[str] = set()
        # spawn, not fork: the parent may hold Dr.Jit / OpenMP threads that a fork would break.
        self._ctx = mp.get_context("spawn")
        self._pool: list[_Worker] = []

    def cancel_scene(self, scene_id: str) -> None:
        self._cancelled.add(scene_id)

    def _next_task(self, pending: list[ShardTask], worker: _Worker) -> ShardTask | None:
        pending[:] = [t for t in pending if t.scene_id not in self._cancelled]
        if not pending:
            return None
        for i, t in enumerate(pending):  # same scene as this worker holds: no reload
            if t.scene_id == worker.scene_id:
                return pending.pop(i)
        busy = {w.scene_id for w in self._pool if w.task is not None}
        for i, t in enumerate(pending):  # a scene nobody is on: spread scenes over workers
            if t.scene_id not in busy:
                return pending.pop(i)
        return pending.pop(0)

    def _assign(self, pending: list[ShardTask], worker: _Worker) -> None:
        task = self._next_task(pending, worker)
        if task is not None:
            worker.task = task
            worker.scene_id = task.scene_id
            worker.conn.send(task)

    def run(self, tasks: Sequence[ShardTask], on_group: OnGroup) -> Iterator[ShardEvent]:
        pending = list(tasks)
        n = min(self.workers, max(1, len(pending)))
        self._pool = [_Worker(self._ctx, self.settings, self.shards_dir) for _ in range(n)]
        try:
            for w in self._pool:
                self._assign(pending, w)
            while any(w.task is not None for w in self._pool):
                handles = {}
                for w in self._pool:
                    if w.task is not None:
                        handles[w.conn] = w
                        handles[w.proc.sentinel] = w
                for h in mp_wait(list(handles), timeout=1.0):
                    w = handles[h]
                    if w.task is None:
                        continue
                    if h is w.conn:
                        try:
                            msg = w.conn.recv()
                        except (EOFError, OSError):
                            continue  # the sentinel reports the death
                        kind = msg[0]
                        if kind == "group":
                            on_group(msg[1])
                            continue
                        task, w.task = w.task, None
                        if kind == "done":
                            yield ShardDone(task, msg[2], temp_path=msg[3], warnings=msg[4])
                        elif kind == "fatal":
                            path, operation, code, _text = msg[2]
                            raise FileOperationError(path, operation, OSError(code, os.strerror(code or 0)))
                        else:
                            w.scene_id = None
                            yield ShardFailed(task, msg[2], msg[3], warnings=msg[4])
                        self._assign(pending, w)
                    elif not w.proc.is_alive():
                        task, w.task = w.task, None
                        code = w.proc.exitcode
                        idx = self._pool.index(w)
                        w.conn.close()
                        self._pool[idx] = _Worker(self._ctx, self.settings, self.shards_dir)
                        yield ShardFailed(task, f"render worker died (exit code {code}) while rendering "
                                                f"shard {task.name}")
                        self._assign(pending, self._pool[idx])
        finally:
            self.close()

    def close(self) -> None:
        for w in self._pool:
            w.stop()
        self._pool = []


# ---------------------------------------------------------------------------------------------
# Ray

_RAY_CACHE: dict[str, SceneCache] = {}


def _ray_build_shard(settings: WorkerSettings, task: ShardTask):
    """Ray task body: render one shard; the per-process scene cache survives between tasks.
    Returns the shard's bytes, its info and the warnings its build raised."""
    key = settings.config_sha256
    cache = _RAY_CACHE.get(key)
    if cache is None:
        _apply_render_threads(settings)
        cache = _RAY_CACHE[key] = SceneCache(settings)
    try:
        with recording_warnings() as caught:
            data, info = build_shard(cache, task)
        return data, info, tuple(caught)
    except Exception:
        cache.close()
        raise


class RayExecutor:
    """One Ray task per shard (see the module docstring)."""

    name = "ray"

    def __init__(self, settings: WorkerSettings, address: str | None = None, num_cpus: int = 2):
        try:
            import ray
        except ImportError as e:
            raise DependencyError("--executor ray needs Ray: pip install 'omnibench[ray]'") from e
        self.ray = ray
        self.settings = settings
        self._started_here = False
        if not ray.is_initialized():
            kwargs = dict(include_dashboard=False, log_to_driver=False, ignore_reinit_error=True)
            if address:
                ray.init(address=address, **kwargs)
            else:
                ray.init(num_cpus=int(num_cpus), **kwargs)
                self._started_here = True
        self._remote = ray.remote(num_cpus=1, max_retries=0)(_ray_build_shard)
        self._cancelled: set[str] = set()
        self._refs: dict = {}

    def cancel_scene(self, scene_id: str) -> None:
        self._cancelled.add(scene_id)
        for ref, task in list(self._refs.items()):
            if task.scene_id == scene_id:
                self.ray.cancel(ref, force=False)
                del self._refs[ref]

    def run(self, tasks: Sequence[ShardTask], on_group: OnGroup) -> Iterator[ShardEvent]:
        ray = self.ray
        settings_ref = ray.put(self.settings)
        self._refs = {self._remote.remote(settings_ref, t): t for t in tasks if t.scene_id not in self._cancelled}
        while self._refs:
            done, _ = ray.wait(list(self._refs), num_returns=1)
            for ref in done:
                task = self._refs.pop(ref, None)
                if task is None:
                    continue
                try:
                    data, info, caught = ray.get(ref)
                except Exception as e:  # RayTaskError wraps the worker's exception
                    cause = getattr(e, "cause", None) or e
                    yield ShardFailed(task, _error_text(cause), str(e))
                    continue
                for _ in range(info.rows):
                    on_group(task.name)
                yield ShardDone(task, info, data=data, warnings=caught)

    def close(self) -> None:
        if self._started_here:
            self.ray.shutdown()
            self._started_here = False
