"""Running a campaign: its runs cut into tasks, the tasks flown on a Dask cluster (a LocalCluster of
single-threaded worker processes by default, an existing scheduler with ``--scheduler``: the same code),
each finished task written at once as one Parquet part, so memory stays flat and nothing finished is
ever flown again.

Why Parquet: the table is typed (floats stay floats, booleans booleans, missing metrics are nulls, not
the string "nan"), compressed per column (the repeated scenario, preset and replay strings cost little),
and a part is written atomically by one call; any number of parts read back as one table with
``pyarrow.dataset``. A CSV would need its types guessed back and quoting for the replay commands.

Tasks. The runs of a campaign are numbered (``run_id``) in the order scenario, preset, point. A task is
up to ``batch_size`` points of one scenario flown with every preset in one call of the batch runner
(:func:`quad_offboard.sim.batch.run_batch`: many vehicles per compiled call, the MRAC presets through
:func:`~quad_offboard.control.fast.mrac_step`, ``pid`` through its compiled twin
:func:`~quad_offboard.control.fast_pid.pid_step`; the gust and noise streams of a point drawn once for
all presets). The thrust-torque plant only (the batch runner's). One level of parallelism: a worker per
core, each task single-threaded (``NUMBA_NUM_THREADS=1`` in the workers, and ``numba.set_num_threads(1)``
in the task for workers started elsewhere).

Checkpoints. The client writes the rows of each finished task to ``parts/task-NNNNN.parquet`` (a
temporary file renamed into place: a part is whole or absent) and appends a line to ``campaign.log``.
``--resume`` skips every task whose part exists. A worker killed mid-task loses nothing finished: the
scheduler gives its unfinished tasks to another worker (the key of a task is fixed, so it is never
flown twice while it is in the scheduler's hands), and a task that failed is retried once before it is
counted as an error (left for the next ``--resume``).
"""

from __future__ import annotations

import dataclasses
import json
import os
import shlex
import socket
import time
import traceback
import uuid
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from quad_offboard.campaign.spec import CampaignSpec, Success, load_campaign
from quad_offboard.campaign.variation import Variation
from quad_offboard.config import ConfigError

PARTS = "parts"
LOG = "campaign.log"
MANIFEST = "manifest.json"
SPEC_COPY = "campaign.yaml"


@dataclass(frozen=True)
class Run:
    """One flight of a campaign: its id, its point (index and axis values) and its variation."""

    run_id: int
    point: int
    values: dict[str, float]
    variation: Variation


@dataclass(frozen=True)
class Task:
    """Points of one scenario flown with every preset (one batch), the unit of retry and of a part."""

    index: int
    scenario: str
    presets: tuple[str, ...]
    #: per preset, the runs (one per point, the same points for every preset)
    runs: tuple[tuple[Run, ...], ...]
    duration_s: float | None
    metrics: tuple[str, ...]
    success: Success

    @property
    def n_runs(self) -> int:
        return sum(len(r) for r in self.runs)


def plan(spec: CampaignSpec) -> list[Task]:
    """Every task of the campaign, deterministically (the same file gives the same tasks and run ids)."""
    values, seeds = spec.points()
    n_points = spec.n_points
    variations = []
    point_values = []
    for i in range(n_points):
        v = {k: float(values[k][i]) for k in values}
        point_values.append(v)
        variations.append(spec.variation(v, None if seeds is None else int(seeds[i])))
    run_base = {}
    rid = 0
    for s in spec.scenarios:
        for p in spec.presets:
            run_base[(s, p)] = rid
            rid += n_points
    tasks: list[Task] = []
    for s in spec.scenarios:
        for a in range(0, n_points, spec.batch_size):
            pts = range(a, min(n_points, a + spec.batch_size))
            runs = tuple(tuple(Run(run_base[(s, p)] + i, i, point_values[i], variations[i]) for i in pts)
                         for p in spec.presets)
            tasks.append(Task(index=len(tasks), scenario=s, presets=tuple(spec.presets), runs=runs,
                              duration_s=spec.duration_s, metrics=tuple(spec.metrics), success=spec.success))
    return tasks


def replay_command(scenario: str, preset: str, variation: Variation, duration_s: float | None) -> str:
    """The ``quad-offboard simulate`` command that flies this run again, exactly."""
    args = ["quad-offboard", "simulate", scenario, "--controller", preset]
    if duration_s is not None:
        args += ["--duration", repr(float(duration_s))]
    return shlex.join(args + variation.cli_args())


# --- the worker side -----------------------------------------------------------------------------------


def _single_thread() -> None:
    """One level of parallelism: the batch kernels' prange on one thread inside a worker."""
    try:
        import numba

        numba.set_num_threads(1)
    except (ImportError, ValueError):  # no numba (the batch path refuses then) or a one-thread layer
        pass


def fly_task(task: Task) -> dict[str, Any]:
    """Fly one task (on a worker) and return its rows, column-wise, with where and how long."""
    _single_thread()
    from quad_offboard.scenario import load_scenario

    t0 = time.perf_counter()
    scenario = load_scenario(task.scenario)
    from quad_offboard.sim.batch import BatchJob, run_batch

    trajectory = scenario.trajectory()  # one reference table for the whole batch
    starts = {}
    jobs = []
    for preset, runs in zip(task.presets, task.runs):
        for run in runs:
            init = run.variation.initial_state(scenario)
            if init not in starts:
                starts[init] = dataclasses.replace(scenario, initial_state=init)
            jobs.append(BatchJob(scenario=starts[init], preset=preset, draw=run.variation.draw(),
                                 trajectory=trajectory))
    results, _ = run_batch(jobs, duration_s=task.duration_s)
    metrics = [{k: getattr(r, k) for k in ("rms_error_last4s_m", "altitude_rms_last4s_m", "max_error_m", "diverged",
                                            "divergence", "diverged_at_s")} for r in results]
    wall = time.perf_counter() - t0
    rows: dict[str, list] = {k: [] for k in ("run_id", "task", "scenario", "preset", "point")}
    axis_names = list(task.runs[0][0].values)
    for k in (*axis_names, "seed", *task.metrics, "success", "replay"):
        rows[k] = []
    i = 0
    for preset, runs in zip(task.presets, task.runs):
        for run in runs:
            m = metrics[i]
            i += 1
            rows["run_id"].append(run.run_id)
            rows["task"].append(task.index)
            rows["scenario"].append(task.scenario)
            rows["preset"].append(preset)
            rows["point"].append(run.point)
            for k in axis_names:
                rows[k].append(run.values[k])
            rows["seed"].append(run.variation.seed)
            for k in task.metrics:
                rows[k].append(m[k])
            rows["success"].append(task.success.judge(m["diverged"], m["rms_error_last4s_m"],
                                                      m["altitude_rms_last4s_m"]))
            rows["replay"].append(replay_command(task.scenario, preset, run.variation, task.duration_s))
    return {"rows": rows, "wall_s": wall, "host": socket.gethostname(), "pid": os.getpid()}


# --- the client side -----------------------------------------------------------------------------------


def part_path(out: Path, index: int) -> Path:
    return out / PARTS / f"task-{index:05d}.parquet"


#: column types of the table (axis values float64): every part has the same schema, whatever its values
COLUMN_TYPES = {"run_id": "int64", "task": "int64", "scenario": "string", "preset": "string", "point": "int64",
                "seed": "int64", "rms_error_last4s_m": "float64", "altitude_rms_last4s_m": "float64",
                "max_error_m": "float64", "diverged": "bool", "divergence": "string", "diverged_at_s": "float64",
                "success": "bool", "replay": "string"}


def part_schema(columns: list[str]):
    """The pyarrow schema of a part with these *columns* (the axes are float64)."""
    import pyarrow as pa

    return pa.schema([(c, pa.type_for_alias(COLUMN_TYPES.get(c, "float64"))) for c in columns])


def write_part(out: Path, index: int, rows: dict[str, list]) -> None:
    """Write one task's rows atomically (a temporary file renamed into place)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    dest = part_path(out, index)
    tmp = dest.with_suffix(f".tmp-{os.getpid()}")
    pq.write_table(pa.table(rows, schema=part_schema(list(rows))), tmp)
    os.replace(tmp, dest)


def finished_tasks(out: Path) -> set[int]:
    """The tasks whose part is on disk (a part is whole: written by rename)."""
    return {int(p.stem.split("-")[1]) for p in (out / PARTS).glob("task-*.parquet")}


def read_results(out: str | Path, columns: list[str] | None = None):
    """All parts of a campaign directory as one pyarrow Table (sorted by run_id)."""
    import pyarrow.dataset as ds

    parts = sorted((Path(out) / PARTS).glob("task-*.parquet"))
    if not parts:
        raise ConfigError(f"{out}: no results (no {PARTS}/task-*.parquet); run quad-offboard campaign first")
    table = ds.dataset([str(p) for p in parts], format="parquet").to_table(columns=columns)
    return table.sort_by("run_id")


def prepare_out(spec: CampaignSpec, source: Path, out: Path, resume: bool) -> None:
    """Create (or check, with *resume*) the output directory: a copy of the campaign file and a manifest."""
    manifest = out / MANIFEST
    if manifest.exists():
        old = json.loads(manifest.read_text())
        if old.get("digest") != spec.digest():
            raise ConfigError(f"{out} holds the results of another campaign ({old.get('name')!r}, or the file "
                              "changed since); choose another --out")
        if not resume and finished_tasks(out):
            raise ConfigError(f"{out} already holds results of this campaign: --resume to continue it, or "
                              "choose another --out")
        return
    if out.exists() and any(out.iterdir()):
        raise ConfigError(f"{out}: exists and is not a campaign directory; choose another --out")
    (out / PARTS).mkdir(parents=True, exist_ok=True)
    (out / SPEC_COPY).write_text(source.read_text())
    manifest.write_text(json.dumps({"name": spec.name, "digest": spec.digest(), "runs": spec.n_runs,
                                    "created": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}, indent=2)
                        + "\n")


@dataclass
class Outcome:
    """What one invocation did."""

    runs_total: int
    runs_skipped: int
    runs_computed: int = 0
    runs_failed: int = 0
    task_errors: int = 0
    tasks_computed: int = 0
    wall_s: float = 0.0
    workers: int = 0

    @property
    def runs_per_s(self) -> float:
        return self.runs_computed / self.wall_s if self.wall_s > 0 else 0.0


def _cluster(workers: int | None, scheduler: str | None):
    """A Dask client: on *scheduler*, or on a LocalCluster of *workers* single-threaded processes."""
    import logging

    from dask.distributed import Client, LocalCluster

    if scheduler:
        return Client(scheduler, timeout="20s"), None
    n = workers or os.cpu_count() or 1
    cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True, dashboard_address=None,
                           silence_logs=logging.ERROR, env={"NUMBA_NUM_THREADS": "1"})
    return Client(cluster), cluster


def run_campaign(source: str | Path, out: str | Path, *, workers: int | None = None, scheduler: str | None = None,
                 resume: bool = False, progress: Callable[[Outcome, int], None] | None = None) -> Outcome:
    """Fly every unfinished task of the campaign file *source* into *out* (see the module docstring)."""
    from dask.distributed import as_completed

    spec = load_campaign(source)
    src = Path(source) if Path(source).exists() else _bundled(source)
    out = Path(out)
    prepare_out(spec, src, out, resume)
    tasks = plan(spec)
    done = finished_tasks(out)
    todo = [t for t in tasks if t.index not in done]
    outcome = Outcome(runs_total=spec.n_runs, runs_skipped=sum(t.n_runs for t in tasks if t.index in done))
    invocation = uuid.uuid4().hex[:8]
    t0 = time.perf_counter()
    if progress:
        progress(outcome, 0)
    if not todo:
        return outcome
    client, cluster = _cluster(workers, scheduler)
    try:
        if scheduler:
            client.wait_for_workers(1, timeout=60)
        outcome.workers = len(client.scheduler_info()["workers"])
        window = max(4, 3 * outcome.workers)
        pending = iter(todo)
        # the key names the campaign and the task: the scheduler never runs one key twice at a time
        key = f"campaign-{spec.digest()}"

        def submit(t: Task):
            return client.submit(fly_task, t, key=f"{key}-task-{t.index:05d}", retries=1, pure=False)

        futures = {}
        for t in _take(pending, window):
            futures[submit(t)] = t
        ac = as_completed(list(futures))
        with open(out / LOG, "a", buffering=1) as log:
            for fut in ac:
                t = futures.pop(fut)
                try:
                    res = fut.result()
                except Exception as exc:  # noqa: BLE001 - a failed task is reported and left for --resume
                    outcome.task_errors += 1
                    log.write(json.dumps({"invocation": invocation, "task": t.index, "error": repr(exc),
                                          "traceback": traceback.format_exception(exc)[-3:]}) + "\n")
                else:
                    write_part(out, t.index, res["rows"])
                    outcome.tasks_computed += 1
                    outcome.runs_computed += t.n_runs
                    outcome.runs_failed += sum(not s for s in res["rows"]["success"])
                    log.write(json.dumps({"invocation": invocation, "task": t.index, "runs": t.n_runs,
                                          "wall_s": round(res["wall_s"], 3), "host": res["host"],
                                          "pid": res["pid"], "t": time.time()}) + "\n")
                fut.release()
                for nt in _take(pending, 1):
                    nf = submit(nt)
                    futures[nf] = nt
                    ac.add(nf)
                outcome.wall_s = time.perf_counter() - t0
                if progress:
                    progress(outcome, len(futures))
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
    outcome.wall_s = time.perf_counter() - t0
    return outcome


def load_copy(directory: str | Path) -> CampaignSpec:
    """The campaign of a results directory (its copy of the file, under the name it ran as)."""
    from quad_offboard.campaign.spec import parse_campaign
    from quad_offboard.config import load_yaml

    d = Path(directory)
    if not (d / MANIFEST).exists():
        raise ConfigError(f"{d}: not a campaign directory (no {MANIFEST}); give the --out of quad-offboard campaign")
    name = json.loads((d / MANIFEST).read_text()).get("name", d.name)
    return parse_campaign(load_yaml(d / SPEC_COPY), name, str(d / SPEC_COPY))


def _take(it: Iterator[Task], n: int) -> list[Task]:
    out = []
    for t in it:
        out.append(t)
        if len(out) == n:
            break
    return out


def _bundled(name: str | Path) -> Path:
    from quad_offboard.config import resolve_config

    return resolve_config(name, "campaigns")
