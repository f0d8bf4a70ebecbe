"""Seeded episode batches: local worker processes or Ray, one JSON line per finished episode.

Layout of an output folder::

    DIR/config.json        the batch's episode settings (a resume must match them)
    DIR/episodes.jsonl     one episode report per line, in finishing order
    DIR/summary.json       written at the end of every run over everything in episodes.jsonl

Each worker process owns its own PyBullet client, kept open across its episodes (each episode
resets the world in it, see ``robots._sim.set_reuse``). A Python exception inside an episode is
returned as a failure record by the worker itself; a worker that dies (segfault, ``os._exit``,
OOM kill) or exceeds the per-episode timeout is replaced and only the episode it was running is
recorded, with reason ``error``.
"""

from __future__ import annotations

import contextlib
import importlib
import json
import multiprocessing as mp
import os
import time
import traceback
from multiprocessing.connection import wait
from pathlib import Path

from retrieval.episode._report import STAGES, _clean
from retrieval.episode._runner import run_episode
from retrieval.episode._stats import quantiles, wilson_interval
from retrieval.errors import ValidationError
from retrieval.scenario import write_atomic
from retrieval.tolerances import TOL

__all__ = [
    "DEFAULT_EPISODE_FN",
    "run_batch",
    "read_results",
    "summarize",
    "format_batch_summary",
    "episode_for_seed",
]

DEFAULT_EPISODE_FN = "retrieval.episode._batch:episode_for_seed"
RESULTS = "episodes.jsonl"
CONFIG = "config.json"
SUMMARY = "summary.json"


def episode_for_seed(seed, **kwargs):
    """The batch's unit of work: one episode on ``robots.generate_scene(seed)``, as a dict.

    The bulky fields (poses, scenario) are dropped to keep the JSON lines small.
    """
    d = run_episode(seed=seed, **kwargs).to_dict()
    d.pop("scenario", None)
    d.get("plan", {}).pop("poses", None)
    return d


def _resolve(fn):
    if callable(fn):
        return fn
    mod, _, name = str(fn).partition(":")
    return getattr(importlib.import_module(mod), name)


def _error_record(seed, message, elapsed=None):
    return {
        "seed": int(seed),
        "success": False,
        "reason": "error",
        "detail": message,
        "times": {"total": elapsed},
    }


def _call(fn, seed, kwargs):
    t0 = time.perf_counter()
    try:
        rec = _resolve(fn)(seed, **kwargs)
        if hasattr(rec, "to_dict"):
            rec = rec.to_dict()
        rec = dict(rec)
        rec["seed"] = int(seed)
        return rec
    except Exception as e:  # noqa: BLE001 - one bad episode must not end the batch
        tb = traceback.format_exc(limit=4).strip().splitlines()
        msg = f"{type(e).__name__}: {e} [{tb[-3].strip() if len(tb) > 2 else ''}]"
        return _error_record(seed, msg, time.perf_counter() - t0)


def _reuse_simulator():
    """Keep this worker's PyBullet simulator open across its episodes: each one resets the
    world in the open client instead of reconnecting and reloading (robots._sim.set_reuse)."""
    try:
        from robots._sim import set_reuse
    except ImportError:  # pragma: no cover - a custom episode function without robots
        return
    set_reuse(True)


def _worker_main(conn, fn, kwargs):
    """Loop of a local worker process: receive a seed, send back its record; None ends it."""
    _reuse_simulator()
    while True:
        try:
            seed = conn.recv()
        except EOFError:
            return
        if seed is None:
            return
        conn.send(_call(fn, seed, kwargs))


# -- results folder -------------------------------------------------------------------------
def read_results(out_dir):
    """The records in ``DIR/episodes.jsonl`` (a torn last line is ignored), by seed."""
    path = Path(out_dir) / RESULTS
    recs = {}
    if not path.exists():
        return recs
    for line in path.read_text().splitlines():
        line = line.strip()
        if not line:
            continue
        try:
            r = json.loads(line)
        except json.JSONDecodeError:
            continue
        if isinstance(r, dict) and "seed" in r:
            recs[int(r["seed"])] = r
    return recs


class _Appender:
    """Appends JSON lines; each append rewrites the file atomically (temp file + os.replace)."""

    def __init__(self, path):
        self.path = Path(path)
        self.text = self.path.read_text() if self.path.exists() else ""
        if self.text and not self.text.endswith("\n"):
            # Drop a torn line left by a killed run.
            self.text = self.text[: self.text.rfind("\n") + 1]

    def append(self, rec):
        self.text += json.dumps(_clean(rec), allow_nan=False, default=str) + "\n"
        write_atomic(self.path, self.text)


def _check_config(out_dir, config):
    path = Path(out_dir) / CONFIG
    if path.exists():
        old = json.loads(path.read_text())
        for k, v in config.items():
            if k in old and old[k] != v:
                raise ValidationError(
                    k, v, f"{out_dir} holds results made with {k}={old[k]!r}; use another --out"
                )
    write_atomic(path, json.dumps(config, indent=2, sort_keys=True))


# -- backends -------------------------------------------------------------------------------
# One math-library thread per episode worker, on both backends: with one worker per core,
# threaded BLAS/OpenMP inside each worker only oversubscribes the cores (small SVDs took
# 27-53 ms instead of 2 ms on a busy 2-core machine), and the same thread count on both
# backends keeps their floating-point results, hence their per-seed outcomes, identical.
WORKER_ENV = {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}


@contextlib.contextmanager
def _environ(extra):
    """``os.environ`` with ``extra`` set (for processes started inside), restored after."""
    saved = {k: os.environ.get(k) for k in extra}
    os.environ.update(extra)
    try:
        yield
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def _run_local(seeds, fn, kwargs, workers, timeout, on_result):
    # spawn: no inherited PyBullet/Open3D/OpenMP state; each worker imports and owns its own.
    ctx = mp.get_context("spawn")
    pending = list(seeds)
    slots = []  # dicts: proc, conn, seed, t0

    def start():
        parent, child = ctx.Pipe()
        p = ctx.Process(target=_worker_main, args=(child, fn, kwargs), daemon=True)
        with _environ(WORKER_ENV):  # a spawned child reads its environment at start
            p.start()
        child.close()
        return {"proc": p, "conn": parent, "seed": None, "t0": None}

    def feed(slot):
        if pending:
            slot["seed"] = pending.pop(0)
            slot["t0"] = time.perf_counter()
            slot["conn"].send(slot["seed"])
        else:
            slot["seed"] = None

    def retire(slot):
        try:
            slot["conn"].close()
        except OSError:
            pass
        if slot["proc"].is_alive():
            slot["proc"].kill()
        slot["proc"].join(timeout=5)

    try:
        for _ in range(max(1, min(workers, len(pending)))):
            s = start()
            slots.append(s)
            feed(s)
        while any(s["seed"] is not None for s in slots):
            busy = [s for s in slots if s["seed"] is not None]
            waitables = [s["conn"] for s in busy] + [s["proc"].sentinel for s in busy]
            wait_s = None
            if timeout:
                now = time.perf_counter()
                wait_s = max(0.0, min(s["t0"] + timeout - now for s in busy))
            ready = wait(waitables, timeout=wait_s)
            for s in busy:
                rec = None
                if s["conn"] in ready:
                    try:
                        rec = s["conn"].recv()
                    except (EOFError, OSError):
                        rec = None
                if rec is not None:
                    on_result(rec)
                    feed(s)
                    continue
                dead = s["proc"].sentinel in ready or not s["proc"].is_alive()
                late = timeout and time.perf_counter() - s["t0"] > timeout
                if dead or late:
                    elapsed = time.perf_counter() - s["t0"]
                    retire(s)
                    if dead:
                        msg = f"worker process died (exit code {s['proc'].exitcode})"
                    else:
                        msg = f"episode exceeded the {timeout:g} s timeout; worker killed"
                    on_result(_error_record(s["seed"], msg, elapsed))
                    fresh = start()
                    s.update(fresh)
                    feed(s)
    finally:
        for s in slots:
            try:
                if s["proc"].is_alive():
                    s["conn"].send(None)
            except (OSError, BrokenPipeError):
                pass
        for s in slots:
            s["proc"].join(timeout=10)
            if s["proc"].is_alive():
                s["proc"].kill()
                s["proc"].join(timeout=5)


def _ray_episode(fn, seed, kwargs):
    _reuse_simulator()  # Ray keeps its worker processes across tasks
    return _call(fn, seed, kwargs)


def _run_ray(seeds, fn, kwargs, workers, timeout, on_result, address=None):
    import ray  # heavy optional dependency (batch extra)

    started_here = False
    if not ray.is_initialized():
        init = {"include_dashboard": False, "log_to_driver": False, "configure_logging": False}
        if address:
            ray.init(address=address, runtime_env={"env_vars": dict(WORKER_ENV)}, **init)
        else:
            # A private local instance: small object store (episodes return small dicts),
            # one CPU per worker so at most `workers` episodes run at once.
            # Workers see this checkout first (as the driver does), whatever is installed.
            # Ray nices its workers by default; on a shared machine they would then starve
            # behind everything else. An episode is the job here: normal priority.
            os.environ.setdefault("RAY_worker_niceness", "0")
            root = str(Path(__file__).resolve().parents[2])
            path = os.pathsep.join([root, *filter(None, [os.environ.get("PYTHONPATH")])])
            ray.init(
                num_cpus=workers,
                object_store_memory=100 * 1024**2,
                runtime_env={"env_vars": {"PYTHONPATH": path, **WORKER_ENV}},
                **init,
            )
        started_here = True
    try:
        remote = ray.remote(num_cpus=1, max_retries=0)(_ray_episode)
        queue = list(seeds)
        refs = {}

        def submit():
            # At most `workers` in flight, so a task's start time is close to its submit time
            # (the timeout then measures the episode, not the queue).
            while queue and len(refs) < workers:
                s = queue.pop(0)
                refs[remote.remote(fn, s, kwargs)] = (s, time.perf_counter())

        submit()
        while refs:
            wait_s = None
            if timeout:
                oldest = min(t0 for _, t0 in refs.values())
                wait_s = max(0.0, oldest + timeout - time.perf_counter())
            done, _ = ray.wait(list(refs), num_returns=1, timeout=wait_s)
            if not done:
                ref = min(refs, key=lambda r: refs[r][1])
                ray.cancel(ref, force=True)
                s, t0 = refs.pop(ref)
                msg = f"episode exceeded the {timeout:g} s timeout"
                on_result(_error_record(s, msg, time.perf_counter() - t0))
            for ref in done:
                s, t0 = refs.pop(ref)
                try:
                    rec = ray.get(ref)
                except Exception as e:  # noqa: BLE001 - a crashed Ray worker is one failure
                    first = str(e).strip().splitlines()[0] if str(e).strip() else ""
                    msg = f"ray worker failed: {type(e).__name__}: {first}"
                    rec = _error_record(s, msg, time.perf_counter() - t0)
                on_result(rec)
            submit()
    finally:
        if started_here:
            ray.shutdown()


# -- driver ---------------------------------------------------------------------------------
def run_batch(
    out_dir,
    *,
    episodes,
    seed=0,
    workers=2,
    backend="local",
    address=None,
    episode_fn=DEFAULT_EPISODE_FN,
    episode_kwargs=None,
    timeout=None,
    retry_errors=False,
    progress=True,
):
    """Run ``episodes`` seeded episodes (seeds ``seed .. seed + episodes - 1``) into ``out_dir``.

    Parameters
    ----------
    out_dir : path
        Results folder; seeds already recorded there are skipped (resume).
    episodes, seed : int
    workers : int
        Parallel worker processes (local) or Ray CPUs (local Ray instance).
    backend : {"local", "ray"}
    address : str, optional
        Ray cluster address; None starts a private local instance.
    episode_fn : str or callable
        ``"module:function"`` taking ``(seed, **episode_kwargs)`` and returning a dict (or an
        object with ``to_dict``). Default: :func:`episode_for_seed`.
    episode_kwargs : dict, optional
        Passed to every episode (e.g. ``safety_margin``, ``image_size``); must match on resume.
    timeout : float, optional
        Seconds per episode before its worker is killed and the episode recorded as ``error``.
    retry_errors : bool
        Rerun seeds whose record has reason ``error`` instead of skipping them.

    Returns
    -------
    dict
        :func:`summarize` of every record in the folder.
    """
    if backend not in ("local", "ray"):
        raise ValidationError("backend", backend, "expected 'local' or 'ray'")
    for name, v, lo in (("episodes", episodes, 1), ("workers", workers, 1), ("seed", seed, 0)):
        if not isinstance(v, int) or v < lo:
            raise ValidationError(name, v, f"expected an integer >= {lo}")
    if timeout is not None and not timeout > 0:
        raise ValidationError("timeout", timeout, "expected seconds > 0")
    kwargs = dict(episode_kwargs or {})
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    fn_name = (
        episode_fn
        if isinstance(episode_fn, str)
        else (f"{episode_fn.__module__}:{episode_fn.__qualname__}")
    )
    _check_config(out_dir, {"episode_fn": fn_name, "episode_kwargs": kwargs})

    done = read_results(out_dir)
    wanted = list(range(seed, seed + episodes))
    todo = [
        s for s in wanted if s not in done or (retry_errors and done[s].get("reason") == "error")
    ]
    appender = _Appender(out_dir / RESULTS)
    bar = None
    counts = {"ok": 0, "n": 0}
    for s in wanted:
        if s in done and s not in todo:
            counts["n"] += 1
            counts["ok"] += bool(done[s].get("success"))
    if progress:
        from tqdm import tqdm  # 13 ms at import, for progress bars only

        bar = tqdm(
            total=len(wanted),
            initial=len(wanted) - len(todo),
            unit="ep",
            desc=f"batch[{backend}]",
            dynamic_ncols=True,
        )

    def on_result(rec):
        appender.append(rec)
        counts["n"] += 1
        counts["ok"] += bool(rec.get("success"))
        if bar is not None:
            bar.update(1)
            bar.set_postfix_str(
                f"success {counts['ok']}/{counts['n']} ({100.0 * counts['ok'] / counts['n']:.0f}%)"
            )

    try:
        if todo:
            if backend == "local":
                _run_local(todo, episode_fn, kwargs, workers, timeout, on_result)
            else:
                _run_ray(todo, episode_fn, kwargs, workers, timeout, on_result, address)
    finally:
        if bar is not None:
            bar.close()
    records = read_results(out_dir)
    summary = summarize([records[s] for s in wanted if s in records])
    summary["skipped_on_resume"] = len(wanted) - len(todo)
    summary["backend"] = backend
    text = json.dumps(_clean(summary), indent=2, allow_nan=False, default=str)
    write_atomic(out_dir / SUMMARY, text)
    return summary


def summarize(records):
    """Success rate (95% Wilson interval), failure reasons, stage times, contact cross-check.

    ``feasible`` restricts to the episodes whose ground-truth scene has a path
    (``ground_truth_feasible``): the planner's reachable success rate.
    """
    recs = list(records)
    n = len(recs)
    ok = sum(bool(r.get("success")) for r in recs)
    feas = [r for r in recs if r.get("ground_truth_feasible")]
    ok_f = sum(bool(r.get("success")) for r in feas)
    reasons = {}
    details = {}
    for r in recs:
        if not r.get("success"):
            reasons[r.get("reason")] = reasons.get(r.get("reason"), 0) + 1
            if r.get("detail"):
                key = f"{r.get('reason')}: {str(r['detail'])[:80]}"
                details[key] = details.get(key, 0) + 1
    times = {st: quantiles([(r.get("times") or {}).get(st) for r in recs]) for st in STAGES}
    # A displaced object without any sampled contact would be a contact left unreported.
    n_contact = n_disp = unreported = 0
    max_disp = []
    for r in recs:
        ex = r.get("execution") or {}
        if not ex:
            continue
        c = len(ex.get("contacts") or [])
        d = ex.get("max_displacement")
        max_disp.append(d)
        n_contact += c > 0
        disp = d is not None and d > TOL.displacement
        n_disp += disp
        unreported += disp and c == 0
    return {
        "episodes": n,
        "successes": ok,
        "success_rate": ok / n if n else None,
        "success_ci95": list(wilson_interval(ok, n)) if n else None,
        "feasible_episodes": len(feas),
        "feasible_successes": ok_f,
        "feasible_success_rate": ok_f / len(feas) if feas else None,
        "feasible_success_ci95": list(wilson_interval(ok_f, len(feas))) if feas else None,
        "failure_reasons": reasons,
        "failure_details": details,
        "episodes_with_contacts": n_contact,
        "episodes_with_displacement_gt_1mm": n_disp,
        "displaced_without_contact": unreported,
        "max_displacement": quantiles(max_disp),
        "stage_times_s": times,
        "seeds_failed": sorted(int(r["seed"]) for r in recs if not r.get("success")),
    }


def format_batch_summary(s):
    """Terminal lines of a :func:`summarize` dict."""

    def rate(k, n_key, ok_key, ci_key):
        if not s.get(n_key):
            return f"{k}: no episodes"
        lo, hi = s[ci_key]
        return (
            f"{k}: {s[ok_key]}/{s[n_key]} = {100 * s[ok_key] / s[n_key]:.1f}%"
            f" (95% CI {100 * lo:.1f}-{100 * hi:.1f}%)"
        )

    lines = [
        rate("success", "episodes", "successes", "success_ci95"),
        rate(
            "success with a feasible exit",
            "feasible_episodes",
            "feasible_successes",
            "feasible_success_ci95",
        ),
        "failures: "
        + (
            ", ".join(
                f"{k} {v}" for k, v in sorted(s["failure_reasons"].items(), key=lambda kv: -kv[1])
            )
            or "none"
        ),
        f"contacts: {s['episodes_with_contacts']} episodes; displaced > 1 mm:"
        f" {s['episodes_with_displacement_gt_1mm']}; displaced without a reported contact:"
        f" {s['displaced_without_contact']}",
        "median stage times: "
        + ", ".join(f"{k} {v['median']:.2f}s" for k, v in s["stage_times_s"].items() if v["n"]),
    ]
    for k, v in list(s.get("failure_details", {}).items())[:8]:
        lines.append(f"  {v} x {k}")
    return "\n".join(lines)
