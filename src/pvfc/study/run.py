"""Running a study: chunks of variants as Dask tasks, each chunk saved as it finishes.

The output folder holds

* ``manifest.json``: the study, its digest, every chunk's variant ids and which chunks
  are done; rewritten atomically after each chunk;
* ``chunks/<chunk>.parquet``: one file per finished chunk, written atomically (a
  temporary name, then a rename), so a chunk file is complete or absent;
* ``metrics.parquet``: every chunk's rows, sorted by variant id, once all are done;
* ``arrays/variant-<id>.nc`` with ``keep: arrays``.

The same call after a crash, a ``kill -9`` or Ctrl-C reads the manifest and the chunk
files and submits only the chunks that are missing: nothing is lost, nothing is done
twice. A worker that dies mid-chunk is the scheduler's business: it resubmits the
task to another worker (Dask's ``allowed-failures``), and ``retries`` covers a task
that raised.
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import errno
import json
import os
import re
import shutil
import time as _time
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from pvfc.io.folder import inside, write_run
from pvfc.io.output import OutputError, OutputSet, check_folder, summary_json
from pvfc.runtime import configure, keep_freed_memory, pin_thread
from pvfc.safeio.atomic import atomic_path, write_text
from pvfc.safeio.places import why_not_written
from pvfc.safeio.render import clip, quote
from pvfc.scenarios.batch import simulate_batch
from pvfc.scenarios.limits import max_workers
from pvfc.scenarios.load import ScenarioError, load_scenario, validate
from pvfc.scenarios.run import simulate_scenario
from pvfc.study.spec import Plan, plan

MANIFEST = "manifest.json"
METRICS = "metrics.parquet"
FORMAT = "pvfc-study/1"


class StudyChangedError(ScenarioError):
    """``--out`` holds another study (its digest differs) and ``force`` was not given."""


@dataclass
class SweepResult:
    """What :func:`sweep` did.

    Attributes
    ----------
    out : Path
        The output folder.
    n_variants : int
        Variants in the study.
    n_chunks : int
        Chunks in the study.
    computed_chunks : list of str
        Chunks computed by this call (the others were found done).
    wall_time_s : float
        Wall time of this call (s), planning and cluster start included.
    table_path : Path
        ``metrics.parquet``.
    """

    out: Path
    n_variants: int
    n_chunks: int
    computed_chunks: list[str]
    wall_time_s: float
    table_path: Path

    def table(self):
        """The metrics table as a ``pandas.DataFrame``.

        Returns
        -------
        pandas.DataFrame
        """
        return read_table(self.out)


# -- in the worker ----------------------------------------------------------------------


def _worker_cpu() -> int | None:
    """This worker's core: its index in a LocalCluster (names 0, 1, …), else None."""
    try:
        from distributed import get_worker

        name = get_worker().name
    except (ImportError, ValueError):
        return None
    try:
        idx = int(name)
    except (TypeError, ValueError):
        return None
    try:
        cores = sorted(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return None
    return cores[idx % len(cores)]


def _flat(metrics: dict) -> dict:
    row = {}
    for k, v in metrics.items():
        if k == "window":
            continue
        if isinstance(v, list | tuple):
            row.update({f"{k}_{i}": (None if x is None else float(x)) for i, x in enumerate(v)})
        elif isinstance(v, bool) or v is None:
            row[k] = v
        elif isinstance(v, int | float):
            row[k] = float(v)
    return row


def _row(vid: int, over: dict, res, keep: str, arrays: str | None) -> dict:
    row = {"id": vid}
    for k, v in over.items():
        row[k] = v
    row.update(
        status=res.status,
        diverged_at=None if res.diverged_at is None else float(res.diverged_at),
        reason=res.reason or "",
        predicted_stable=bool(res.margins.get("stable")) if res.margins else None,
        warnings="; ".join(res.warnings),
    )
    row.update(_flat(res.metrics))
    if keep in ("summary", "arrays"):
        row["summary"] = summary_json(res.summary())
    if keep == "arrays" and arrays is not None:
        res.save(Path(arrays) / f"variant-{vid:06d}.nc")
    return row


def run_chunk(
    base: dict,
    variants: list,
    keep: str = "metrics",
    arrays: str | None = None,
    chunk_size: int | None = None,
):
    """Run one chunk of variants (one ``vmap`` call) and return its table rows.

    This is the Dask task; it also runs in-process (``workers=0``).

    Parameters
    ----------
    base : dict
        The base scenario as plain data (``Scenario.model_dump(mode="json")``).
    variants : list
        ``[(id, {"key.path": value}), …]``, all of one structure group.
    keep : str
        ``metrics``, ``summary`` or ``arrays``.
    arrays : str, optional
        Folder for the variants' ``result.nc`` (``keep: arrays``).
    chunk_size : int, optional
        The study's chunk size: a shorter chunk (a group's last) is padded to it, so
        every chunk of a group runs the one compiled program (default: the chunk's
        length).

    Returns
    -------
    list of dict
        One row per variant.
    """
    # first call in this worker process: float64, the cache, XLA's threads on the
    # worker's own core (later calls return at once)
    cpu = _worker_cpu()
    if cpu is not None:  # a Dask worker named by its index, as LocalCluster names them
        keep_freed_memory()
    configure(cpu=cpu)
    pin_thread(cpu)  # the compiled loop runs on this (the task's) thread

    scenario = validate(base)
    ids = [v[0] for v in variants]
    overs = [dict(v[1]) for v in variants]
    # every chunk at the study's lane count: one program per group, and the bits that
    # sweep-rerun reproduces (see simulate_batch's ``pad``)
    B = max(chunk_size or len(overs), len(overs))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the findings are in each row (margins, warnings)
        try:
            b = simulate_batch(scenario, overs, chunk_size=B, check=False, pad=True)
            return [
                _row(i, o, r, keep, arrays) for i, o, r in zip(ids, overs, b.results, strict=True)
            ]
        except ScenarioError:
            pass
        rows = []
        # one variant the batch refused (a build error): the others still run
        for i, o in zip(ids, overs, strict=True):
            try:
                r = simulate_batch(scenario, [o], chunk_size=B, check=False, pad=True).results[0]
                rows.append(_row(i, o, r, keep, arrays))
            except ScenarioError as e:
                rows.append({"id": i, **o, "status": "error", "reason": str(e), "warnings": ""})
        return rows


# -- files ------------------------------------------------------------------------------


def _value_column(values: list):
    """A varied key's values as one parquet column: numbers and booleans as they are,
    anything else (strings, lists, mixed types) as JSON text."""
    kinds = {type(v) for v in values if v is not None}
    if kinds <= {int, float} or kinds <= {bool} or kinds <= {str}:
        return values
    return [json.dumps(v) for v in values]


def _write_parquet(path: Path, rows: list[dict], keys: list[str]) -> None:
    import pyarrow as pa
    import pyarrow.parquet as pq

    cols: dict[str, list] = {}
    names: list[str] = []
    for r in rows:
        for k in r:
            if k not in cols:
                cols[k] = []
                names.append(k)
    for k in names:
        cols[k] = [r.get(k) for r in rows]
    for k in keys:
        if k in cols:
            cols[k] = _value_column(cols[k])
    table = pa.table({k: cols[k] for k in names})
    with atomic_path(path) as tmp:
        pq.write_table(table, tmp)


def _read_manifest(out: Path) -> dict | None:
    """The study folder's manifest, its structure checked (``None``: there is none)."""
    p = out / MANIFEST
    if not p.is_file():
        return None
    try:
        if p.stat().st_size > 2**30:
            raise ValueError("larger than 1 GB")
        m = json.loads(p.read_text(encoding="utf-8"))
    except (OSError, ValueError) as e:
        raise ScenarioError(f"{p}: not a readable study manifest ({clip(str(e), 200)})") from None
    why = _manifest_problem(m)
    if why:
        raise ScenarioError(f"{p}: a damaged study manifest ({why}); start the study in a "
                            "new folder, or --force to start again here")  # fmt: skip
    return m


def _manifest_problem(m) -> str | None:
    """What is wrong with a manifest's structure (``None``: nothing), so that no later
    step meets a missing key, a wrong type or a chunk file outside ``chunks/``."""
    if not isinstance(m, dict):
        return f"a {type(m).__name__}, not a mapping"
    want = {"digest": str, "study": dict, "base": dict, "keys": list, "variants": list,
            "chunks": dict, "done": dict}  # fmt: skip
    for k, kind in want.items():
        if not isinstance(m.get(k), kind):
            return f"{k!r}: expected a {kind.__name__}, got {quote(m.get(k))}"
    if not all(isinstance(v, dict) for v in m["variants"]):
        return "'variants': every variant must be a mapping"
    n = len(m["variants"])
    for cid, ids in m["chunks"].items():
        if not (isinstance(ids, list) and all(type(i) is int and 0 <= i < n for i in ids)):
            return f"chunk {quote(cid)}: expected variant ids from 0 to {n - 1}"
    for cid, rec in m["done"].items():
        if cid not in m["chunks"] or not isinstance(rec, dict):
            return f"'done': {quote(cid)} is not a chunk of the study"
        if rec.get("file") != f"chunks/{cid}.parquet":
            return f"'done': {quote(cid)} names the file {quote(rec.get('file'))}"
    return None


def _readable_parquet(f: Path) -> bool:
    import pyarrow.parquet as pq

    try:
        pq.ParquetFile(f).metadata  # noqa: B018  the footer: a truncated file has none
    except Exception:  # pyarrow raises several kinds for a damaged file
        return False
    return True


def _read_parquet(f: Path):
    """A parquet table, a damaged file an input error naming it."""
    import pyarrow.parquet as pq

    try:
        return pq.read_table(f)
    except Exception as e:  # pyarrow raises several kinds for a damaged file
        raise ScenarioError(
            f"{f}: not a readable parquet table ({type(e).__name__}: {clip(str(e), 200)})"
        ) from None


def _write_manifest(out: Path, m: dict) -> None:
    write_text(out / MANIFEST, json.dumps(m, indent=1) + "\n")


def _new_manifest(p: Plan) -> dict:
    return {
        "format": FORMAT,
        "digest": p.digest,
        "created": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
        "study": p.study.model_dump(mode="json"),
        "base": p.base.model_dump(mode="json"),
        "keys": p.keys,
        "variants": p.variants,
        "chunks": p.chunks,
        "done": {},
    }


def _prepare(p: Plan, out: Path, force: bool) -> dict:
    """The manifest to continue from: a new one, or the folder's own for this study
    (``out`` exists: :func:`_exclusive` made it and holds its lock)."""
    m = _read_manifest(out)
    if m is None and any(out.iterdir()):
        raise ScenarioError(
            f"--out {out}: the folder is not empty and holds no study ({MANIFEST}); "
            "choose a new or empty folder"
        )
    if m is not None and m.get("digest") != p.digest:
        if not force:
            raise StudyChangedError(
                f"--out {out} holds another study (its study file or base scenario "
                f"changed: digest {str(m.get('digest'))[:12]} vs {p.digest[:12]}); "
                "resume with the unchanged study, choose another --out, or --force "
                "to discard its results and start again"
            )
        for name in ("chunks", "arrays"):
            shutil.rmtree(out / name, ignore_errors=True)
        with contextlib.suppress(FileNotFoundError):
            (out / METRICS).unlink()
        m = None
    if m is None:
        m = _new_manifest(p)
    (out / "chunks").mkdir(exist_ok=True)
    # a chunk file written before the manifest could record it (killed in between) is
    # complete (written atomically): adopt it
    for cid in p.chunks:
        f = out / "chunks" / f"{cid}.parquet"
        if f.is_file() and not _readable_parquet(f):
            f.unlink()  # a damaged chunk of its own (truncated, overwritten): again
        if cid not in m["done"] and f.is_file():
            m["done"][cid] = {"file": f"chunks/{cid}.parquet", "adopted": True}
        elif cid in m["done"] and not f.is_file():
            del m["done"][cid]  # recorded but removed since: compute it again
    _write_manifest(out, m)
    return m


def read_table(out: str | Path):
    """The study's table (``metrics.parquet``, else the finished chunks so far).

    Parameters
    ----------
    out : str or path-like
        The study's output folder.

    Returns
    -------
    pandas.DataFrame
        One row per variant, sorted by ``id``.
    """
    import pyarrow as pa

    out = Path(out)
    if (out / METRICS).is_file():
        return _read_parquet(out / METRICS).to_pandas()
    files = sorted((out / "chunks").glob("*.parquet"))
    if not files:
        raise ScenarioError(f"{out}: no study results ({METRICS} or chunks/*.parquet)")
    t = pa.concat_tables([_read_parquet(f) for f in files], promote_options="permissive")
    return t.to_pandas().sort_values("id").reset_index(drop=True)


def _assemble(out: Path, m: dict) -> Path:
    import pyarrow as pa
    import pyarrow.parquet as pq

    files = [out / "chunks" / f"{cid}.parquet" for cid in m["chunks"]]
    t = pa.concat_tables([_read_parquet(f) for f in files], promote_options="permissive")
    t = t.sort_by("id")
    with atomic_path(out / METRICS) as tmp:
        pq.write_table(t, tmp)
    return out / METRICS


# -- the client -------------------------------------------------------------------------


def _cluster_env() -> dict:
    """Environment for worker processes: they import this pvfc (its source folder on
    ``PYTHONPATH``), and JAX in each worker leaves its threads to ``configure``."""
    src = str(Path(__file__).resolve().parents[2])  # src/pvfc/study/run.py -> src
    old = os.environ.get("PYTHONPATH", "")
    return {"PYTHONPATH": src + (os.pathsep + old if old else "")}


def default_workers() -> int:
    """One worker per core this process may use.

    Returns
    -------
    int
    """
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):
        return max(1, os.cpu_count() or 1)


#: Dask's scheduler address schemes
SCHEMES = ("tcp", "tls", "inproc", "ucx", "ws", "wss")


def check_workers(workers: int | None) -> None:
    """Refuse a worker count that is not an integer from 0 to
    :func:`pvfc.scenarios.limits.max_workers` (each worker is a process holding JAX
    and a compiled loop: some 0.5 GB).

    Parameters
    ----------
    workers : int or None
        ``--workers`` (``None``: the default).

    Raises
    ------
    ScenarioError
        Naming the option, the value and the range.
    """
    if workers is None:
        return
    hi = max_workers()
    if isinstance(workers, bool) or not isinstance(workers, int) or not 0 <= workers <= hi:
        raise ScenarioError(
            f"--workers: expected an integer from 0 to {hi} (4 per core; PVFC_MAX_WORKERS "
            f"raises it), got {quote(workers)}"
        )


def check_scheduler(address: str | None) -> None:
    """Refuse a Dask scheduler address that is not ``SCHEME://HOST[:PORT]``.

    Parameters
    ----------
    address : str or None
        ``--scheduler``.

    Raises
    ------
    ScenarioError
        Naming the value and the form expected.
    """
    if address is None:
        return
    m = re.fullmatch(r"([a-z]+)://([A-Za-z0-9._\-\[\]:]+?)(?::([0-9]{1,5}))?/?", address)
    if not m or m.group(1) not in SCHEMES or (m.group(3) and int(m.group(3)) > 65535):
        raise ScenarioError(
            f"--scheduler: expected an address such as tcp://host:8786 (schemes "
            f"{', '.join(SCHEMES)}), got {quote(address)}"
        )


def sweep(
    study,
    out: str | Path,
    workers: int | None = None,
    scheduler: str | None = None,
    force: bool = False,
    progress: Callable[[int, int], None] | None = None,
    log: Callable[[str], None] | None = None,
) -> SweepResult:
    """Run a study, resumably; write ``metrics.parquet`` into ``out``.

    Parameters
    ----------
    study
        A study preset name, a ``.yaml``/``.toml`` file, a mapping or a :class:`Study`.
    out : str or path-like
        Output folder (new, empty, or this study's folder to resume).
    workers : int, optional
        Worker processes of a local Dask cluster (default: one per core). ``0`` runs
        every chunk in this process, without Dask.
    scheduler : str, optional
        Address of a running Dask scheduler (``tcp://host:8786``) instead of a local
        cluster. The workers must see ``out`` only with ``keep: arrays``.
    force : bool
        Discard the results of another study in ``out`` and start again.
    progress : callable, optional
        ``(variants_done, variants_total)`` after each chunk (and once at the start).
    log : callable, optional
        Receives one-line messages (the dashboard's address, resumed chunks).

    Returns
    -------
    SweepResult

    Raises
    ------
    ScenarioError
        An invalid study or ``out``; :class:`StudyChangedError` for another study's folder.
    """
    t0 = _time.perf_counter()
    if workers is not None and scheduler is not None:
        raise ScenarioError("--workers and --scheduler: give one of them, not both")
    check_workers(workers)
    check_scheduler(scheduler)
    say = log or (lambda _msg: None)
    out = check_folder(out)  # before the study is expanded
    p = plan(study)
    made = not os.path.lexists(out)
    try:
        with _exclusive(out):
            return _sweep(p, out, workers, scheduler, force, progress, say, t0)
    except OSError as e:
        if e.errno not in _WRITE_ERRORS and "No space left" not in str(e):
            raise
        if made:  # the folder it made goes again while it holds nothing
            for d in (out / "chunks", out):
                with contextlib.suppress(OSError):
                    d.rmdir()
        raise OutputError(
            f"--out {quote(str(out))}: cannot write the study ({why_not_written(e)}); its "
            "finished chunks are kept: the same command resumes"
        ) from None


#: the errors of a write the machine refused (a full disk or quota, a read-only or
#: unwritable folder): an input error of the output place, not a crash
_WRITE_ERRORS = (errno.ENOSPC, errno.EDQUOT, errno.EROFS, errno.EACCES, errno.EPERM)


@contextlib.contextmanager
def _exclusive(out: Path):
    """Hold an exclusive lock on the folder ``out`` (created if missing) for the study's
    run: a second ``pvfc sweep`` on it is refused instead of computing the same chunks
    and racing on the manifest. The kernel drops the lock with the process, so a study
    killed with ``kill -9`` resumes at once."""
    if out.exists() and not out.is_dir():
        raise ScenarioError(f"--out {out}: exists and is not a folder")
    out.mkdir(parents=True, exist_ok=True)
    try:
        import fcntl
    except ImportError:  # not POSIX: no lock
        yield
        return
    fd = os.open(out, os.O_RDONLY)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise ScenarioError(
                f"--out {out}: another pvfc sweep is running on this folder; wait for it "
                "(or stop it: the study resumes from its finished chunks)"
            ) from None
        yield
    finally:
        os.close(fd)


def _sweep(p: Plan, out: Path, workers, scheduler, force, progress, say, t0) -> SweepResult:
    m = _prepare(p, out, force)
    arrays = None
    if p.study.keep == "arrays":
        (out / "arrays").mkdir(exist_ok=True)
        arrays = str((out / "arrays").resolve())
    todo = [cid for cid in p.chunks if cid not in m["done"]]
    total = len(p.variants)
    done = total - sum(len(p.chunks[c]) for c in todo)
    if m["done"]:
        say(f"resuming: {len(m['done'])} of {len(p.chunks)} chunks already done")
    if progress:
        progress(done, total)
    computed: list[str] = []

    def finished(cid: str, rows: list[dict]) -> None:
        nonlocal done
        _write_parquet(out / "chunks" / f"{cid}.parquet", rows, p.keys)
        m["done"][cid] = {
            "file": f"chunks/{cid}.parquet",
            "finished": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
        }
        _write_manifest(out, m)
        computed.append(cid)
        done += len(p.chunks[cid])
        if progress:
            progress(done, total)

    base = p.base.model_dump(mode="json")
    args = {cid: [(i, p.variants[i]) for i in p.chunks[cid]] for cid in todo}
    if todo and workers == 0:
        for cid in todo:
            finished(cid, run_chunk(base, args[cid], p.study.keep, arrays, p.study.chunk_size))
    elif todo:
        _run_dask(p, args, base, arrays, workers, scheduler, finished, say)
    path = _assemble(out, m)
    return SweepResult(out, total, len(p.chunks), computed, _time.perf_counter() - t0, path)


def _run_dask(p, args, base, arrays, workers, scheduler, finished, say) -> None:
    from distributed import Client, LocalCluster, as_completed

    with contextlib.ExitStack() as stack:
        if scheduler:
            try:
                client = stack.enter_context(Client(scheduler, timeout="20s"))
            except (OSError, TimeoutError) as e:
                raise ScenarioError(f"--scheduler {scheduler}: cannot connect ({e})") from None
        else:
            n = workers or default_workers()
            cluster = stack.enter_context(
                LocalCluster(
                    n_workers=n,
                    threads_per_worker=1,
                    processes=True,
                    dashboard_address=":0",  # a free port: several studies may run at once
                    env=_cluster_env(),
                    silence_logs=40,
                )
            )
            client = stack.enter_context(Client(cluster))
        say(f"Dask dashboard: {client.dashboard_link}")
        futures = {}
        for cid, variants in args.items():
            f = client.submit(
                run_chunk,
                base,
                variants,
                p.study.keep,
                arrays,
                p.study.chunk_size,
                key=f"pvfc-{p.digest[:10]}-{cid}",
                retries=p.study.retries,
                pure=False,
            )
            futures[f.key] = (cid, f)
        for fut in as_completed([f for _, f in futures.values()]):
            cid = futures[fut.key][0]
            finished(cid, fut.result())
            fut.release()


def rerun_variant(
    out: str | Path, vid: int, *, duration: float | None = None, check_only: bool = False
):
    """Re-run one variant of a study exactly, with all its arrays.

    Parameters
    ----------
    out : str or path-like
        The study's output folder.
    vid : int
        The variant's ``id`` (its row in ``metrics.parquet``).
    duration : float, optional
        Override of the simulated time (s); the default re-runs it as in the study.
    check_only : bool
        Only find and validate the variant's scenario, and return it.

    Returns
    -------
    Result or Scenario
        The variant's run, bit for bit its row's: the study's program of
        ``chunk_size`` lanes runs it again (with ``chunk_size: 1``, and with a
        ``duration`` override, :func:`pvfc.simulate` runs it); the scenario with
        ``check_only``.
    """
    out = Path(out)
    m = _read_manifest(out)
    if m is None:
        raise ScenarioError(f"{out}: not a study folder (no {MANIFEST})")
    n = len(m["variants"])
    if not (isinstance(vid, int) and 0 <= vid < n):
        raise ScenarioError(f"--variant {vid}: no such variant (0 to {n - 1})")
    base = validate(m["base"])
    s = load_scenario(base, *(f"{k}={json.dumps(v)}" for k, v in m["variants"][vid].items()))
    if check_only:
        return s
    configure()
    B = int(m["study"].get("chunk_size") or 1)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        if duration is not None or B == 1:
            return simulate_scenario(s, duration=duration)
        # the study ran this variant in a vmapped program of B lanes: the same program
        # (the variant in every lane) gives its row's bits exactly
        return simulate_batch(s, [{}], chunk_size=B, check=False, pad=True).results[0]


def rerun_to_folder(out: str | Path, vid: int, folder: str | Path, *, figures: bool = True):
    """Re-run one variant of a study into a result folder: ``pvfc sweep-rerun``.

    Parameters
    ----------
    out : str or path-like
        The study's output folder.
    vid : int
        The variant's ``id`` (its row in ``metrics.parquet``).
    folder : str or path-like
        The result folder (``result.nc``, ``summary.json``, the figures), written as a
        set (:class:`~pvfc.io.output.OutputSet`) and replaced as a whole.
    figures : bool
        Draw the figures.

    Returns
    -------
    Result
        The variant's run (:func:`rerun_variant`), bit for bit its row's.

    Raises
    ------
    ScenarioError
        Not a study folder, no such variant, or ``folder`` would replace the study's.
    OutputError
        ``folder`` cannot be prepared or written.
    """
    out, folder = Path(out), Path(folder)
    if inside(out / MANIFEST, folder):
        raise ScenarioError(
            f"--out {folder} would replace the study folder {out}; choose another --out"
        )
    rerun_variant(out, vid, check_only=True)  # a wrong folder or id: before --out is touched
    with OutputSet.prepare(folder) as oset:
        res = rerun_variant(out, vid)
        write_run(res, oset.staging, figures)
        try:
            oset.commit()
        except OSError as e:
            raise OutputError(str(e)) from None
    return res
