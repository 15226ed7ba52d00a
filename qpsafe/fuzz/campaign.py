"""A campaign: rounds of the state machine until the time is up, on one process, a pool, or Dask.

**Rounds.** One round is one Hypothesis run of :class:`.machine.FuzzMachine` with a seed, a
budget of examples and a bound on shrinking; it returns one shrunk case per breach class found.
The client runs rounds until ``seconds`` are spent; each new round is told the classes already
found (they end an example quietly) so that the search keeps looking for new ones.

**The shared example database — served from the client.** The client owns the only persistent
database (``--db DIR``, Hypothesis's ``DirectoryBasedExampleDatabase``). Each round gets a
snapshot of its entries with its arguments and starts by replaying them (Hypothesis's reuse
phase, on an in-memory copy); the failures it then finds are recorded by an in-memory database
and come back with its result, and the client writes them into ``DIR`` and into the snapshot the
next rounds get. So a case found on any worker replays on every worker that runs a later round,
and in the next campaign — with no shared file system: the entries travel in the task's arguments
and result, which is all a Dask cluster offers by default (a directory database on shared storage
would need NFS on every host, and concurrent writers).

**Scale-out.** ``workers = 1``: rounds in this process. ``workers = N``: a pool of N processes.
``scheduler = "tcp://host:port"``: a Dask distributed cluster (the rounds are tasks; ``workers``
rounds in flight, default: the cluster's thread count). The workers must run the same qpsafe.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import time
import warnings
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

from hypothesis import HealthCheck, Phase, Verbosity, settings
from hypothesis import seed as hyp_seed
from hypothesis.database import DirectoryBasedExampleDatabase, ExampleDatabase, InMemoryExampleDatabase
from hypothesis.stateful import get_state_machine_test

from .case import Bounds, Case
from .machine import STATS, Breach, Spec, make_machine, spec_for

STEPS = 8                 # rules per example (stateful_step_count)


# -- the example database ------------------------------------------------------------------------------
class Namespaced(ExampleDatabase):
    """Keys prefixed by the campaign's identity (set-up text, mode, bounds), so that entries of one
    set-up or mode never replay in another."""

    def __init__(self, inner: ExampleDatabase, prefix: bytes):
        super().__init__()
        self.inner, self.prefix = inner, prefix
        self.keys: set[bytes] = set()   # the un-prefixed keys Hypothesis used

    def save(self, key: bytes, value: bytes) -> None:
        self.keys.add(key)
        self.inner.save(self.prefix + key, value)

    def fetch(self, key: bytes):
        self.keys.add(key)
        return self.inner.fetch(self.prefix + key)

    def delete(self, key: bytes, value: bytes) -> None:
        self.inner.delete(self.prefix + key, value)


class Recording(InMemoryExampleDatabase):
    """An in-memory database whose final content is what a round sends back."""

    def entries(self) -> dict[str, list[str]]:
        return {k.hex(): sorted(v.hex() for v in vs) for k, vs in self.data.items() if vs}


def namespace(spec: Spec) -> bytes:
    ident = json.dumps([spec.config_path, spec.config_toml, spec.mode, asdict(spec.bounds), spec.variations])
    return hashlib.sha256(ident.encode()).hexdigest()[:16].encode() + b":"


def _from_entries(entries: dict[str, list[str]]) -> InMemoryExampleDatabase:
    db = InMemoryExampleDatabase()
    for k, vs in entries.items():
        for v in vs:
            db.save(bytes.fromhex(k), bytes.fromhex(v))
    return db


# -- one round -----------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Round:
    spec: Spec
    seed: int
    max_examples: int
    shrink_seconds: float
    snapshot: dict[str, list[str]] = field(default_factory=dict)  # database entries (un-prefixed keys)
    steps: int = STEPS


@dataclass
class RoundResult:
    worker: str
    found: list[dict[str, Any]]           # {"class", "violation", "case"} per breach class
    replayed: list[str]                   # classes the snapshot's entries reproduced here
    entries: dict[str, list[str]]         # database entries this round saved (un-prefixed keys)
    examples: int
    ticks: int
    seconds: float
    quiet: dict[str, int]
    errors: list[str]
    first_found: float | None = None      # seconds from the round's start to its first breach
    valid: int = 0                        # examples with a valid start (what max_examples counts)
    least_body: dict[str, float] = field(default_factory=dict)   # per capsule, the least clearance seen


def _breaches(exc: BaseException) -> tuple[list[Breach], list[str]]:
    """The Breach exceptions in what Hypothesis raised (one, or a group of one per class)."""
    if isinstance(exc, Breach):
        return [exc], []
    if isinstance(exc, BaseExceptionGroup):
        out, errs = [], []
        for e in exc.exceptions:
            b, r = _breaches(e)
            out += b
            errs += r
        return out, errs
    return [], [f"{type(exc).__name__}: {exc}"]


def _hypothesis_run(spec: Spec, db: ExampleDatabase | None, phases, max_examples: int, seed: int,
                    steps: int) -> tuple[list[Breach], list[str]]:
    machine = make_machine(spec)
    hyp_seed(seed)(machine)
    test = get_state_machine_test(machine, settings=settings(
        max_examples=max_examples, deadline=None, suppress_health_check=list(HealthCheck),
        stateful_step_count=steps, verbosity=Verbosity.quiet, database=db, phases=phases,
        report_multiple_bugs=True, derandomize=False, print_blob=False))
    try:
        test()
    except Exception as exc:  # noqa: BLE001 - Hypothesis raises the breaches it shrank
        return _breaches(exc)
    return [], []


def _worker_name() -> str:
    try:
        from distributed import get_worker

        return get_worker().address
    except (ImportError, ValueError):
        return f"pid {os.getpid()}"


def replay_snapshot(spec: Spec, snapshot: dict[str, list[str]]) -> list[str]:
    """Replay database entries here (Hypothesis reuse phase only); the classes they reproduce."""
    if not snapshot:
        return []
    db = Namespaced(_from_entries(snapshot), b"")
    found, _ = _hypothesis_run(replace(spec, known=frozenset()), db, (Phase.explicit, Phase.reuse), 1, 0, STEPS)
    return sorted({b.violation.key for b in found})


def run_round(r: Round) -> RoundResult:
    """Replay the snapshot, then search (generate + shrink) with the known classes quiet."""
    import hypothesis.internal.conjecture.engine as engine

    logging.getLogger("qpsafe").setLevel(logging.ERROR)
    engine.MAX_SHRINKING_SECONDS = r.shrink_seconds  # bound shrinking; the best case so far is kept
    # On a Dask worker, the worker's own threads draw from the global `random` module while a
    # strategy runs; Hypothesis then warns about `random` in strategies. Ours never use it.
    warnings.filterwarnings("ignore", message="Do not use the `random` module inside strategies")
    t0 = time.perf_counter()
    e0, k0, q0, v0 = STATS.examples, STATS.ticks, dict(STATS.quiet), STATS.valid
    STATS.first_found = None
    STATS.least_body.clear()
    replayed = replay_snapshot(r.spec, r.snapshot)
    rec = Recording()
    spec = replace(r.spec, known=r.spec.known | frozenset(replayed))
    found, errors = _hypothesis_run(spec, Namespaced(rec, b""), (Phase.generate, Phase.target, Phase.shrink),
                                    r.max_examples, r.seed, r.steps)
    out = []
    for b in found:
        out.append({"class": b.violation.key, "violation": b.violation.to_json(), "case": b.case.to_json()})
    quiet = {k: v - q0.get(k, 0) for k, v in STATS.quiet.items() if v - q0.get(k, 0)}
    return RoundResult(_worker_name(), out, replayed, rec.entries(), STATS.examples - e0, STATS.ticks - k0,
                       time.perf_counter() - t0, quiet, errors,
                       None if STATS.first_found is None else STATS.first_found - t0, STATS.valid - v0,
                       dict(STATS.least_body))


# -- executors -----------------------------------------------------------------------------------------
class _Inline:
    """Rounds in this process, one at a time (workers = 1)."""

    slots = 1

    def submit(self, r: Round):
        return r

    def wait(self, pending: list) -> tuple[Any, RoundResult]:
        r = pending[0]
        return r, run_round(r)

    def replay_everywhere(self, spec: Spec, snapshot) -> dict[str, list[str]]:
        return {_worker_name(): replay_snapshot(spec, snapshot)}

    def close(self) -> None:
        pass


class _Pool:
    """A pool of processes on this machine (workers = N)."""

    def __init__(self, n: int):
        import multiprocessing as mp
        from concurrent.futures import ProcessPoolExecutor

        self.slots = n
        self.ex = ProcessPoolExecutor(n, mp_context=mp.get_context("spawn"))

    def submit(self, r: Round):
        return self.ex.submit(run_round, r)

    def wait(self, pending: list):
        from concurrent.futures import FIRST_COMPLETED, wait

        done, _ = wait(pending, return_when=FIRST_COMPLETED)
        f = next(iter(done))
        return f, f.result()

    def replay_everywhere(self, spec: Spec, snapshot) -> dict[str, list[str]]:
        futs = [self.ex.submit(_replay_named, spec, snapshot) for _ in range(self.slots)]
        return dict(f.result() for f in futs)

    def close(self) -> None:
        self.ex.shutdown(cancel_futures=True)


def _replay_named(spec: Spec, snapshot) -> tuple[str, list[str]]:
    return _worker_name(), replay_snapshot(spec, snapshot)


class _Dask:
    """Rounds as tasks on a Dask distributed cluster (scheduler = "tcp://host:port")."""

    def __init__(self, address: str, n: int | None):
        from distributed import Client

        self.client = Client(address, timeout="20s")
        threads = sum(self.client.nthreads().values()) or 1
        self.slots = n or threads

    def submit(self, r: Round):
        return self.client.submit(run_round, r, pure=False)

    def wait(self, pending: list):
        from distributed import wait

        done = wait(pending, return_when="FIRST_COMPLETED").done
        f = next(iter(done))
        return f, f.result()

    def replay_everywhere(self, spec: Spec, snapshot) -> dict[str, list[str]]:
        return self.client.run(replay_snapshot, spec, snapshot)

    def close(self) -> None:
        self.client.close()


# -- the campaign --------------------------------------------------------------------------------------
@dataclass
class CampaignResult:
    config: str
    mode: str
    seconds: float
    seed: int
    workers: int
    scheduler: str | None
    bounds: Bounds
    breaches: list[dict[str, Any]] = field(default_factory=list)
    examples: int = 0
    ticks: int = 0
    rounds: int = 0
    worker_seconds: float = 0.0
    wall_seconds: float = 0.0
    first_breach_seconds: float | None = None   # from the start to the first breach being hit (before shrinking)
    first_report_seconds: float | None = None   # ... to the first shrunk case coming back
    replayed_everywhere: dict[str, list[str]] = field(default_factory=dict)
    quiet: dict[str, int] = field(default_factory=dict)
    errors: list[str] = field(default_factory=list)
    least_body: dict[str, float] = field(default_factory=dict)  # per capsule, the least clearance (m) at
    # any tick's end of the tested mode: a proven lower bound (exact below machine.LEAST_EXACT, and
    # wherever a capsule comes within its radius of a fixture; else within L/64 of the truth)

    @property
    def breached(self) -> bool:
        return bool(self.breaches)

    def to_json(self) -> dict[str, Any]:
        d = asdict(self)
        d["ticks_per_worker_second"] = self.ticks / self.worker_seconds if self.worker_seconds else None
        return d


def run_campaign(config: str | Path, mode: str, seconds: float, *, seed: int = 0, db_dir: str | Path | None = None,
                 workers: int = 1, scheduler: str | None = None, bounds: Bounds | None = None,
                 shrink_seconds: float = 20.0, variations: bool = True, known: frozenset[str] = frozenset(),
                 stop_on_breach: bool = False,
                 on_progress: Callable[[CampaignResult, float], None] | None = None) -> CampaignResult:
    """Search ``config`` in ``mode`` for ``seconds`` (then finish the rounds in flight).

    ``known``: breach classes not to report (open bugs pinned elsewhere); they are counted in
    ``quiet``, and the search goes on looking for other classes. ``stop_on_breach``: submit no new
    round once a breach has come back (the benchmark's time to first breach).
    """
    logging.getLogger("qpsafe").setLevel(logging.ERROR)
    spec = spec_for(config, mode, bounds=bounds or Bounds(), variations=variations)
    res = CampaignResult(spec.config_path, mode, seconds, seed, workers, scheduler, spec.bounds)
    t0 = time.perf_counter()
    ns = namespace(spec)
    disk = Namespaced(DirectoryBasedExampleDatabase(str(db_dir)), ns) if db_dir else None
    found: dict[str, dict[str, Any]] = {}

    def add(item: dict[str, Any], worker: str, source: str) -> None:
        key = item["class"]
        case = Case.from_json(item["case"])
        old = found.get(key)
        if old is None or case.ticks < Case.from_json(old["case"]).ticks:
            if old is None and res.first_report_seconds is None:
                res.first_report_seconds = time.perf_counter() - t0
            found[key] = {**item, "worker": worker, "source": source,
                          "found_at_seconds": round(time.perf_counter() - t0, 3)}

    # 1. what the database already holds: replayed here first (shrinks kept as they are)
    snapshot: dict[str, list[str]] = {}
    if disk is not None:
        import hypothesis.internal.conjecture.engine as engine

        engine.MAX_SHRINKING_SECONDS = shrink_seconds
        prev, _ = _hypothesis_run(spec, disk, (Phase.explicit, Phase.reuse), 1, 0, STEPS)
        for b in prev:
            add({"class": b.violation.key, "violation": b.violation.to_json(), "case": b.case.to_json()},
                _worker_name(), "database")
        if prev:
            res.first_breach_seconds = time.perf_counter() - t0
        for k in disk.keys:
            vals = sorted(v.hex() for v in disk.inner.fetch(ns + k))
            if vals:
                snapshot[k.hex()] = vals

    # 2. search rounds until the time is up
    ex: Any = _Dask(scheduler, workers if workers > 1 else None) if scheduler else (
        _Pool(workers) if workers > 1 else _Inline())
    res.workers = ex.slots
    rate = 4.0              # valid examples per second per worker, refined as rounds come back
    pending: list = []
    started: dict[int, float] = {}
    n = 0
    try:
        while True:
            left = seconds - (time.perf_counter() - t0)
            while left > 0.5 and len(pending) < ex.slots and not (stop_on_breach and found):
                budget = min(max(left / 2, 2.0), 15.0)
                r = Round(replace(spec, known=frozenset(found) | known), seed * 1_000_003 + n, max(5, int(rate * budget)),
                          min(shrink_seconds, max(2.0, left)), dict(snapshot))
                h = ex.submit(r)
                pending.append(h)
                started[id(h)] = time.perf_counter() - t0
                n += 1
            if not pending:
                break
            handle, rr = ex.wait(pending)
            pending.remove(handle)
            if rr.first_found is not None:
                at = started.pop(id(handle), 0.0) + rr.first_found
                if res.first_breach_seconds is None or at < res.first_breach_seconds:
                    res.first_breach_seconds = at
            res.rounds += 1
            res.examples += rr.examples
            res.ticks += rr.ticks
            res.worker_seconds += rr.seconds
            res.errors += rr.errors
            for k, v in rr.quiet.items():
                res.quiet[k] = res.quiet.get(k, 0) + v
            for k, v in rr.least_body.items():
                res.least_body[k] = min(res.least_body.get(k, v), v)
            if rr.seconds > 0 and rr.valid and not rr.found:
                rate = 0.5 * rate + 0.5 * rr.valid / rr.seconds
            for item in rr.found:
                add(item, rr.worker, "search")
            for k, vals in rr.entries.items():
                cur = set(snapshot.get(k, []))
                for v in vals:
                    if disk is not None and v not in cur:
                        disk.save(bytes.fromhex(k), bytes.fromhex(v))
                snapshot[k] = sorted(cur | set(vals))
            if on_progress:
                res.breaches = list(found.values())
                on_progress(res, time.perf_counter() - t0)
        # 3. every case found replays on every worker (its database entry), and from its JSON here
        if snapshot and found:
            res.replayed_everywhere = ex.replay_everywhere(replace(spec, known=frozenset()), snapshot)
    finally:
        ex.close()
    from .replay import run_case

    for key, item in found.items():
        out = run_case(Case.from_json(item["case"]), stop_at_first=True)
        item["replays"] = any(v.key == key for v in out.counting(mode))
    res.breaches = sorted(found.values(), key=lambda b: b["class"])
    res.wall_seconds = time.perf_counter() - t0
    return res


def write_report(path: str | Path, res: CampaignResult) -> None:
    Path(path).write_text(json.dumps(res.to_json(), indent=1, default=str) + "\n")
