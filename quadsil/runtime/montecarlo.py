"""Running a Monte Carlo campaign: locally on a process pool, or on a Dask cluster.

Runs are grouped in chunks of one controller. A built-in's chunk is one call of the compiled
batch loop (run_batch); a plug-in's runs are flown one by one by the interface's offline path
(run_plugin), each by a controller the worker builds afresh from the spec and parameter
strings the chunk carries (nothing unpicklable crosses to a worker). Finished rows are
appended to ``runs.csv`` as chunks complete (flushed and synced), so an interrupted campaign
is resumed by running the same command again: runs already in ``runs.csv`` are not flown
again. Once every run is in, the file is rewritten in the campaign's order (controller, then
run index), so the local pool and Dask leave the same file. A chunk whose worker dies is
retried once on its own; if it fails again its runs are written as ``failed`` and the
campaign goes on.
"""

from __future__ import annotations

import concurrent.futures as cf
import csv
import logging
import math
import multiprocessing
import os
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from quadsil.control.number_text import format_table, format_value
from quadsil.runtime.progress_line import CountProgress
from quadsil.runtime.rundir import atomic_file
from quadsil.sim.campaign import (
    NOISE_FIELDS,
    CampaignController,
    CampaignRun,
    VarySpec,
    campaign_runs,
    run_config,
)
from quadsil.sim.offline_kernel import TRACKED_AXES

log = logging.getLogger(__name__)

INDEX_COLUMNS = ("iae", "itae", "ise", "itse", "rms", "max", "ts")
VALUE_COLUMNS = ("dist.amp", "dist.freq", "dist.phase", "mass", "inertia", "x0.x", "x0.y",
                 "x0.z", "yaw0") + NOISE_FIELDS + ("noise.seed",)
COLUMNS = (
    ("run_id", "controller", "index", "status")
    + VALUE_COLUMNS
    + tuple(f"{a}_{i}" for a in TRACKED_AXES for i in INDEX_COLUMNS)
    + ("tilt_deg", "thrust_max_hover")
)
#: Environment variable naming a run whose worker kills itself (fault injection for tests).
FAULT_KILL_RUN_ENV = "QUADSIL_FAULT_KILL_RUN"


@dataclass(frozen=True)
class Chunk:
    """Runs of one controller flown by one task: ``controller`` is its label (the rows'
    ``controller`` column); ``kind`` a built-in's name (batched kernel) or None, then
    ``spec`` and ``params`` (strings) name the plug-in the worker builds."""

    mission: str
    controller: str
    model: str
    gains: str
    runs: tuple[tuple[str, int, tuple[tuple[str, float], ...]], ...]  # (run_id, index, values)
    kind: str | None = None
    spec: str | None = None
    params: tuple[tuple[str, str], ...] = ()
    duration_s: float | None = None

    def __post_init__(self) -> None:
        if self.kind is None and self.spec is None:  # Chunk(mission, "rfbl", ...): a built-in
            object.__setattr__(self, "kind", self.controller)


def one_numba_thread() -> None:
    """Worker initializer: one numba thread per worker process (the workers are the
    parallelism), without changing the parent's environment."""
    import numba

    numba.set_num_threads(1)


def builtin_options(kind: str, params: tuple[tuple[str, str], ...]) -> dict:
    """make_config's ``observer`` and ``feedforward`` from a built-in's parameters."""
    from quadsil.control.builtin import BUILTIN_CLASSES
    from quadsil.control.registry import params_for

    p = params_for(BUILTIN_CLASSES[kind], dict(params))
    return {"observer": p.observer, "feedforward": p.feedforward}


def chunk_base_config(chunk: Chunk) -> object:
    """The RunConfig every run of ``chunk`` starts from (run_config applies its draws)."""
    from quadsil.runtime.offline_runs import make_config

    options = builtin_options(chunk.kind, chunk.params) if chunk.kind else {}
    return make_config(chunk.mission, controller=chunk.kind or "rfbl", model=chunk.model,
                       gains=chunk.gains if chunk.kind else "paper", log_every=0,
                       duration_s=chunk.duration_s, **options)


def fly_plugin(spec: str, params: tuple[tuple[str, str], ...], config: object) -> object:
    """One run of a plug-in by the interface's offline path: a controller built here from
    ``spec`` and ``params`` (strings), flown on ``config``."""
    from quadsil.control.registry import build, resolve
    from quadsil.sim.plugin_runner import run_plugin

    return run_plugin(config, build(resolve(spec), dict(params)))


def _row(chunk: Chunk, run_id: str, index: int, values: tuple, status: str) -> dict:
    row: dict = {"run_id": run_id, "controller": chunk.controller, "index": index,
                 "status": status}
    row.update(dict(values))
    return row


def _result_row(chunk: Chunk, run: tuple, result: object) -> dict:
    row = _row(chunk, *run, result.status)
    for axis in TRACKED_AXES:
        for name in INDEX_COLUMNS:
            v = result.axes[axis][name]
            row[f"{axis}_{name}"] = "" if v is None else v
    row["tilt_deg"] = result.peaks["tilt_deg"]
    row["thrust_max_hover"] = result.peaks["thrust_max_hover"]
    return row


def fly_chunk(chunk: Chunk) -> list[dict]:
    """Fly every run of a chunk (this runs in a worker): a built-in's in one batch, a
    plug-in's one by one (a run whose controller fails is a ``failed`` row of its own)."""
    from quadsil.control.plugin import ControllerError
    from quadsil.sim.runner import run_batch

    kill = os.environ.get(FAULT_KILL_RUN_ENV)
    if kill and any(run_id == kill for run_id, _, _ in chunk.runs):
        os._exit(17)  # fault injection: the worker dies as a crashed process would
    base = chunk_base_config(chunk)
    configs = [run_config(base, dict(values)) for _, _, values in chunk.runs]
    if chunk.kind:
        return [_result_row(chunk, run, result)
                for run, result in zip(chunk.runs, run_batch(configs))]
    rows = []
    for run, config in zip(chunk.runs, configs):
        try:
            rows.append(_result_row(chunk, run, fly_plugin(chunk.spec, chunk.params, config)))
        except ControllerError as exc:
            rows.append(_row(chunk, *run, f"failed: {exc}"))
    return rows


def failed_rows(chunk: Chunk, reason: str) -> list[dict]:
    return [_row(chunk, *run, f"failed: {reason}") for run in chunk.runs]


def make_chunks(mission: str, model: str, gains: str, runs: Iterable[CampaignRun],
                size: int, duration_s: float | None = None) -> list[Chunk]:
    by_controller: dict[str, tuple[CampaignController, list]] = {}
    for r in runs:
        by_controller.setdefault(r.controller.label, (r.controller, []))[1].append(
            (r.run_id, r.index, tuple(sorted(r.values.items())))
        )
    chunks = []
    for label, (c, items) in by_controller.items():
        kind = None if c.kind is None else c.kind.name.lower()
        for k in range(0, len(items), size):
            chunks.append(Chunk(mission, label, model, gains, tuple(items[k : k + size]),
                                kind=kind, spec=None if kind else c.spec, params=c.params,
                                duration_s=duration_s))
    return chunks


class ResultsFile:
    """``runs.csv``: appended row by row, flushed and synced after every chunk."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.done: set[str] = set()
        if path.exists():
            with path.open(newline="") as fh:
                for row in csv.DictReader(fh):
                    self.done.add(row["run_id"])
        new = not path.exists() or path.stat().st_size == 0
        self._fh = path.open("a", newline="")
        self._writer = csv.DictWriter(self._fh, fieldnames=COLUMNS, extrasaction="ignore")
        if new:
            self._writer.writeheader()
            self._flush()

    def _flush(self) -> None:
        self._fh.flush()
        os.fsync(self._fh.fileno())

    def append(self, rows: list[dict]) -> None:
        for row in rows:
            self._writer.writerow(row)
            self.done.add(row["run_id"])
        self._flush()

    def close(self) -> None:
        self._fh.close()


def write_in_order(path: Path, order: list[str]) -> None:
    """Rewrite runs.csv with its rows in ``order`` of run id (atomically; rows whose id is
    not in ``order`` go last, as they were)."""
    rows = read_rows(path)
    rank = {run_id: k for k, run_id in enumerate(order)}
    ordered = sorted(rows, key=lambda r: rank.get(r["run_id"], len(rank)))
    if ordered == rows:
        return
    with atomic_file(path) as fh:
        writer = csv.DictWriter(fh, fieldnames=COLUMNS, extrasaction="ignore")
        writer.writeheader()
        writer.writerows(ordered)


def _run_local(chunks: list[Chunk], workers: int, on_rows: Callable[[list[dict]], None]) -> None:
    ctx = multiprocessing.get_context("spawn")
    retry: list[Chunk] = []
    with cf.ProcessPoolExecutor(max_workers=workers, mp_context=ctx,
                                initializer=one_numba_thread) as pool:
        futures = {pool.submit(fly_chunk, c): c for c in chunks}
        for future in cf.as_completed(futures):
            chunk = futures[future]
            try:
                on_rows(future.result())
            except Exception as exc:  # a dead worker breaks the pool: retry alone below
                log.warning("chunk of %s (%d runs) failed: %s", chunk.controller,
                            len(chunk.runs), exc)
                retry.append(chunk)
    for chunk in retry:  # each on its own, so one bad chunk cannot take others with it
        with cf.ProcessPoolExecutor(max_workers=1, mp_context=ctx,
                                    initializer=one_numba_thread) as pool:
            try:
                on_rows(pool.submit(fly_chunk, chunk).result())
            except Exception as exc:
                reason = type(exc).__name__
                log.error("chunk of %s failed twice (%s): its %d runs are marked failed",
                          chunk.controller, reason, len(chunk.runs))
                on_rows(failed_rows(chunk, reason))


#: Wall seconds to reach a Dask scheduler before saying it is not there.
SCHEDULER_TIMEOUT_S = 10.0


class SchedulerError(ConnectionError):
    """No Dask scheduler answers at the address given (the message names it and the fix)."""


def dask_client(address: str, timeout_s: float | None = None):
    """A distributed Client of the scheduler at ``address``; SchedulerError within
    ``timeout_s`` (default SCHEDULER_TIMEOUT_S) when none answers."""
    from distributed import Client

    timeout_s = SCHEDULER_TIMEOUT_S if timeout_s is None else timeout_s
    try:
        return Client(address, timeout=timeout_s)
    except (OSError, TimeoutError) as exc:
        raise SchedulerError(
            f"no Dask scheduler answers at {address} within {timeout_s:g} s ({exc}); start "
            "one (`dask scheduler --host 127.0.0.1`, docs/formats.md) or leave out --scheduler"
        ) from None


def _run_dask(chunks: list[Chunk], scheduler: str | object,
              on_rows: Callable[[list[dict]], None]) -> None:
    from distributed import Client, as_completed

    client = scheduler if isinstance(scheduler, Client) else dask_client(scheduler)
    try:
        futures = {client.submit(fly_chunk, c, retries=1, pure=False): c for c in chunks}
        for future in as_completed(list(futures)):
            chunk = futures[future]
            try:
                on_rows(future.result())
            except Exception as exc:
                reason = type(exc).__name__
                log.error("chunk of %s failed on the cluster (%s): %d runs marked failed",
                          chunk.controller, reason, len(chunk.runs))
                on_rows(failed_rows(chunk, reason))
    finally:
        if client is not scheduler:
            client.close()


def run_campaign(
    out_dir: Path,
    mission: str,
    controllers: list,
    n: int,
    spec: VarySpec,
    seed: int,
    model: str = "paper",
    gains: str = "paper",
    workers: int = 2,
    scheduler: str | object | None = None,
    chunk_size: int = 50,
    progress: bool = True,
    duration_s: float | None = None,
) -> Path:
    """Fly (or finish) a campaign into ``out_dir``; returns the path of runs.csv.
    ``controllers``: ControllerKinds or CampaignControllers (sim/campaign.py);
    ``duration_s``: fly each run this long (None: the mission's duration)."""
    out_dir.mkdir(parents=True, exist_ok=True)
    results = ResultsFile(out_dir / "runs.csv")
    planned = campaign_runs(controllers, n, spec, seed)
    runs = [r for r in planned if r.run_id not in results.done]
    total = n * len(controllers)
    chunks = make_chunks(mission, model, gains, runs, chunk_size, duration_s)

    # a resumed campaign: the time left comes from the pace of this run's runs
    shown = CountProgress(total, enabled=None if progress else False, start=len(results.done))

    def on_rows(rows: list[dict]) -> None:
        results.append(rows)
        shown.show(len(results.done), "campaign runs done")

    try:
        shown.show(len(results.done), "campaign runs done")
        if chunks:
            if scheduler is not None:
                _run_dask(chunks, scheduler, on_rows)
            elif workers <= 1:
                for chunk in chunks:
                    on_rows(fly_chunk(chunk))
            else:
                _run_local(chunks, workers, on_rows)
    finally:
        results.close()
        shown.end()
    if len(results.done) >= total:
        write_in_order(out_dir / "runs.csv", [r.run_id for r in planned])
    return out_dir / "runs.csv"


def read_rows(path: Path) -> list[dict]:
    with path.open(newline="") as fh:
        return list(csv.DictReader(fh))


def summarise(rows: list[dict]) -> dict:
    """Median, P95, worst and failure rate of each index per controller and axis."""
    out: dict = {}
    for controller in sorted({r["controller"] for r in rows}):
        mine = [r for r in rows if r["controller"] == controller]
        ok = [r for r in mine if r["status"] == "completed"]
        entry: dict = {"runs": len(mine), "completed": len(ok),
                       "failure_rate": 1.0 - len(ok) / len(mine) if mine else 0.0, "axes": {}}
        for axis in TRACKED_AXES:
            entry["axes"][axis] = {}
            for name in ("iae", "itae", "ise", "itse", "rms", "max"):
                values = np.array([float(r[f"{axis}_{name}"]) for r in ok]) if ok else np.array([])
                if values.size:
                    entry["axes"][axis][name] = {
                        "median": float(np.median(values)),
                        "p95": float(np.percentile(values, 95)),
                        "worst": float(values.max()),
                    }
        out[controller] = entry
    return out


def format_summary(summary: dict) -> str:
    """Per controller and axis: median, P95 and worst IAE, and the failure rate."""
    rows = []
    for controller, entry in summary.items():
        for axis, indices in entry["axes"].items():
            iae = indices.get("iae")
            if iae is None:
                continue
            rows.append((controller, axis, format_value(iae["median"]), format_value(iae["p95"]),
                         format_value(iae["worst"]), f"{entry['failure_rate']:.1%}"))
    header = ("controller", "axis", "IAE median", "IAE P95", "IAE worst", "failures")
    return format_table(header, rows, align="llrrrr")


def plot_distributions(rows: list[dict], path: Path) -> Path:
    """Box plots of the completed runs' IAE per axis, a box (and colour) per controller."""
    from quadsil.runtime.plots import AXIS_UNITS, label, plt, save

    controllers = sorted({r["controller"] for r in rows})
    fig, axes = plt.subplots(1, len(TRACKED_AXES), figsize=(4 * len(TRACKED_AXES), 4.5))
    for ax, axis in zip(axes, TRACKED_AXES):
        data = [[float(r[f"{axis}_iae"]) for r in rows
                 if r["controller"] == c and r["status"] == "completed"] for c in controllers]
        boxes = ax.boxplot([d if d else [math.nan] for d in data], tick_labels=controllers,
                           patch_artist=True, medianprops={"color": "k"})
        for k, box in enumerate(boxes["boxes"]):
            box.set(facecolor=f"C{k % 10}", alpha=0.5)
        label(ax, f"IAE {axis} ({AXIS_UNITS[axis]} s)", xlabel="controller",
              title=f"IAE, {axis} axis")
    runs = sum(r["status"] == "completed" for r in rows)
    return save(fig, path, f"Monte Carlo: IAE over {runs} completed runs", dpi=100)
