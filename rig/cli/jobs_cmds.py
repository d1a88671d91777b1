"""`rig queue`, `rig worker`, `rig scan` and `rig stack ls | show | verify`: the unattended side.

Every command finds the data directory (and its jobs database) the way `rig capture` does: from
--config / $RIG_CONFIG's data_dir, overridden by $RIG_DATA_DIR. `--json` prints machine-readable
output for scripts and monitoring.
"""

from __future__ import annotations

import json
from dataclasses import asdict
from datetime import datetime, timezone
from pathlib import Path

import click

from rig.cli.exit_codes import ERROR, PARTIAL, exit_error, exit_interrupted, exit_partial, on_interrupt
from rig.cli.progress import StageProgress, quiet
from rig.cli.reconstruct_cmds import stack_group
from rig.cli.params import FiniteFloat, parked_option
from rig.cli.root import load_config, main

config_option = click.option("--config", "config_file", envvar="RIG_CONFIG", type=click.Path(dir_okay=False),
                             help="Rig file (default: $RIG_CONFIG, else the simulated rig); gives the data directory.")
json_option = click.option("--json", "as_json", is_flag=True, help="Machine-readable output.")


def _data_dir(config_file: str | None) -> Path:
    return load_config(config_file).data_root()


def _queue(config_file: str | None):
    from rig.jobs.queue import JobQueue

    return JobQueue.for_data_dir(_data_dir(config_file))


def _when(t: float | None) -> str:
    return "-" if t is None else datetime.fromtimestamp(t, timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ")


def _echo_json(value) -> None:
    click.echo(json.dumps(value, indent=1, default=str))


def _job_line(job) -> str:
    what = job.payload.get("stack_id") or job.key
    err = f"  ({job.last_error})" if job.last_error and job.state in ("failed", "dead") else ""
    return f"{job.id:5d}  {job.state:8s} {job.attempts}/{job.max_attempts}  {job.kind:11s} {what}{err}"


# ----------------------------------------------------------------------------- queue


@main.group("queue", short_help="The on-device job queue.")
def queue_group() -> None:
    """The on-device job queue (reconstructions of complete stacks)."""


@queue_group.command("add", short_help="Queue the reconstruction of stacks.")
@click.argument("stacks", nargs=-1, required=True, type=click.Path())
@click.option("--requeue", is_flag=True, help="Put an already queued stack back to queued (e.g. after a repair); "
                                             "one being reconstructed runs again once that attempt ends.")
@config_option
@json_option
def queue_add(stacks, requeue, config_file, as_json) -> None:
    """Queue the reconstruction of complete stacks (a stack without COMPLETE is refused).

    Each stack is queued or refused on its own: exit status 3 when some were refused (each is
    named with the reason), 2 when all were.
    """
    from rig.jobs.errors import NotQueueable
    from rig.jobs.pipeline import enqueue_stack

    added, refused = [], []
    with _queue(config_file) as q:
        for s in stacks:
            if not Path(s).is_dir():  # refused on its own, as a corrupt stack is: the others are queued
                refused.append(f"cannot queue {s}: {'not a folder' if Path(s).exists() else 'no such folder'}")
                continue
            try:
                added.append(enqueue_stack(q, s, requeue=requeue))
            except NotQueueable as exc:
                refused.append(str(exc))
    if as_json:
        _echo_json([{**job.to_json(), "created": created} for job, created in added])
    else:
        for job, created in added:
            said = "queued" if created else "queued again" if requeue else "already queued"
            click.echo(f"{said}: job {job.id} ({job.state}) {job.payload['stack']}")
    if refused and not added:
        exit_error(refused[0] if len(refused) == 1 else f"none of the {len(refused)} stacks was queued",
                   [] if len(refused) == 1 else refused)
    if refused:
        exit_partial(f"{len(refused)} of {len(stacks)} stacks not queued", refused)


@queue_group.command("ls", short_help="List jobs with state and attempts.")
@click.option("--state", "states", multiple=True, type=click.Choice(["queued", "running", "done", "failed", "dead"]),
              help="Only jobs in this state (repeatable).")
@config_option
@json_option
def queue_ls(states, config_file, as_json) -> None:
    """List the jobs with their state and attempts."""
    with _queue(config_file) as q:
        jobs, counts = q.list(states or None), q.counts()
    if as_json:
        _echo_json({"counts": counts, "jobs": [j.to_json() for j in jobs]})
        return
    for job in jobs:
        click.echo(_job_line(job))
    click.echo(", ".join(f"{n} {s}" for s, n in counts.items()))


@queue_group.command("show", short_help="One job: payload, lease, result, history.")
@click.argument("job_id", type=click.IntRange(min=1))
@config_option
@json_option
def queue_show(job_id, config_file, as_json) -> None:
    """One job: payload, lease, result and its history."""
    with _queue(config_file) as q:
        job, events = q.get(job_id), q.events(job_id)
    if as_json:
        _echo_json({**job.to_json(), "events": events})
        return
    click.echo(_job_line(job))
    for key in ("stack", "out"):
        if key in job.payload:
            click.echo(f"  {key}: {job.payload[key]}")
    if job.lease_owner:
        click.echo(f"  lease: {job.lease_owner} until {_when(job.lease_expires)}")
    if job.state == "failed":
        click.echo(f"  next attempt after {_when(job.not_before)}")
    if job.result is not None:
        click.echo(f"  result: {json.dumps(job.result)}")
    for e in events:
        click.echo(f"  {_when(e['at'])}  {e['event']}" + (f": {e['detail']}" if e["detail"] else ""))


def _operator(action: str):
    @click.argument("job_id", type=click.IntRange(min=1))
    @config_option
    @json_option
    def command(job_id, config_file, as_json) -> None:
        with _queue(config_file) as q:
            job = getattr(q, action)(job_id)
        if as_json:
            _echo_json(job.to_json())
        else:
            click.echo(_job_line(job))
    return command


queue_group.command("retry", short_help="Requeue a failed or dead job.", help="Put a failed or dead job back to queued, attempts reset.")(_operator("retry"))
queue_group.command("cancel", short_help="Send an unfinished job to dead.", help="Send a job that is not done to dead (a worker running it drops it).")(_operator("cancel"))


@queue_group.command("purge", short_help="Delete finished jobs (outputs stay).")
@click.option("--dead", "include_dead", is_flag=True, help="Delete dead jobs too.")
@config_option
@json_option
def queue_purge(include_dead, config_file, as_json) -> None:
    """Delete finished jobs from the queue (their outputs stay)."""
    with _queue(config_file) as q:
        n = q.purge(include_dead)
    _echo_json({"deleted": n}) if as_json else click.echo(f"deleted {n} jobs")


# ----------------------------------------------------------------------------- worker


@main.command("worker", short_help="Reconstruct queued stacks.")
@click.option("--once", "mode", flag_value="once", help="Run one job (if any is ready), then exit.")
@click.option("--drain", "mode", flag_value="drain", help="Run jobs until none is ready, then exit.")
@click.option("--executor", default="local", show_default=True, help="'local' or dask://HOST:PORT (a Dask scheduler).")
@click.option("--slots", type=click.IntRange(min=1), default=1, show_default=True, help="Jobs run at once.")
@click.option("--overlap/--no-overlap", default=True, show_default=True,
              help="Start the next job beside one whose rest keeps one core busy (a reconstruction's bundle "
                   "adjustment), its memory budget less what the running job holds.")
@click.option("--lease-s", type=FiniteFloat(min=1.0), default=60.0, show_default=True,
              help="Lease length; a dead worker's job is taken again after it.")
@click.option("--stop-grace-s", type=FiniteFloat(min=0.0), default=20.0, show_default=True,
              help="On SIGTERM, how long a running job may take to finish before it is given back.")
@click.option("--nice", type=click.IntRange(0, 19), default=10, show_default=True, help="CPU niceness (I/O runs idle-class).")
@config_option
@json_option
def worker_cmd(mode, executor, slots, overlap, lease_s, stop_grace_s, nice, config_file, as_json) -> None:
    """Reconstruct queued stacks (forever, unless --once or --drain).

    SIGTERM (systemd's stop) ends it with status 0, Ctrl-C with 130, once the running job has
    finished or been given back to the queue. With --once or --drain, status 3 when a job failed
    (each is listed with its error).
    """
    from rig.jobs.db import db_path
    from rig.jobs.service import serve
    from rig.jobs.worker import WorkerConfig

    config = WorkerConfig(lease_s=lease_s, slots=slots, stop_grace_s=stop_grace_s, overlap=overlap)
    report = serve(db_path(_data_dir(config_file)), executor, mode or "forever", config, nice)
    if as_json:
        _echo_json(report.__dict__)
    else:
        click.echo(f"worker: {report.done} done, {report.failed} failed (will retry), {report.dead} dead, "
                   f"{report.given_back} given back, {report.lost} lost leases")
    if report.stopped_by == "SIGINT":
        exit_interrupted("the worker stopped taking jobs", [f"{report.given_back} running jobs went back to the queue; "
                                                            "start `rig worker` again to go on"])
    if report.problems and mode in ("once", "drain"):
        exit_partial(f"worker: {len(report.problems)} jobs did not complete (`rig queue show ID` for their history)",
                     report.problems)


# ----------------------------------------------------------------------------- scan


@main.command("scan", short_help="Capture the whole bed and queue each stack.")
@click.option("--bed", help="Bed id (the rig file's name; checked against it).")
@click.option("--plan", "plan_name", envvar="RIG_PLAN", default="circle15deg", show_default=True,
              help="Plan preset name or plan YAML file ($RIG_PLAN).")
@click.option("--resume", is_flag=True, help="Continue the bed's last unfinished scan if there is one (else start one).")
@click.option("--no-progress", is_flag=True, help="No progress bar.")
@parked_option
@config_option
@json_option
def scan_cmd(bed, plan_name, resume, no_progress, parked, config_file, as_json) -> None:
    """Capture every plant of the bed, queue each stack, record the run; failed plants are skipped.

    Exit status 3 when some plants failed (each is listed with its reason), 2 when all did.
    """
    from rig.jobs.scan import run_scan, scan_queue

    cfg = load_config(config_file)
    with on_interrupt("the scan and its current stack are marked interrupted",
                      f"resume with: rig scan --resume{' --config ' + config_file if config_file else ''}"), \
            StageProgress("scan", enabled=not no_progress and not quiet(), unit="shot") as bar, \
            scan_queue(cfg.data_root()) as q:
        record = run_scan(cfg, plan_name, q, bed=bed, resume=resume, progress=bar if bar.enabled else None,
                          assume_parked=parked)
    failed = [p for p in record.plants if p.state != "done"]
    summary = [f"{p.plant_id}: {p.state}: {p.reason}" for p in failed]
    if as_json:
        _echo_json(record.to_json())
        if failed:
            raise click.exceptions.Exit(ERROR if len(failed) == len(record.plants) else PARTIAL)
        return
    click.echo(f"scan {record.id} of bed {record.bed} ({record.plan}): {len(record.plants) - len(failed)} of "
               f"{len(record.plants)} plants captured and queued, {_when(record.started)} - {_when(record.ended)}")
    for p in record.plants:
        detail = f"job {p.job_id}  {p.stack}" if p.state == "done" else p.reason
        click.echo(f"  {p.plant_id}: {p.state}  {detail}")
    if len(failed) == len(record.plants):
        exit_error(f"scan {record.id}: no plant captured", summary)
    if failed:
        exit_partial(f"scan {record.id}: {len(failed)} of {len(record.plants)} plants not captured "
                     "(resume with: rig scan --resume)", summary)


# ----------------------------------------------------------------------------- stacks


@stack_group.command("ls", short_help="List stacks with state and queue job.")
@config_option
@json_option
def stack_ls(config_file, as_json) -> None:
    """The stacks under the data directory with their state and queue job."""
    from rig.jobs.stacks import list_stacks

    with _queue(config_file) as q:
        stacks = list_stacks(_data_dir(config_file), q)
    if as_json:
        _echo_json([s.to_json() for s in stacks])
        return
    for s in stacks:
        job = f"job {s.job_id} {s.job_state}" if s.job_id else "not queued"
        click.echo(f"{s.id}  {s.status:11s} {s.images}/{s.planned} images  {job}" + (f"  ({s.reason})" if s.reason else ""))


@stack_group.command("show", short_help="One stack: state, plan, images, job.")
@click.argument("stack")
@config_option
@json_option
def stack_show(stack, config_file, as_json) -> None:
    """One stack (a path, or an id under the data directory): state, plan, images, queue job."""
    from rig.jobs.stacks import resolve_stack, summarise

    path = resolve_stack(_data_dir(config_file), stack)
    with _queue(config_file) as q:
        s = summarise(path, q)
    if as_json:
        _echo_json(s.to_json())
    else:
        for key, value in s.to_json().items():
            click.echo(f"{key}: {value}")
    if s.status == "unreadable":  # shown as the listing shows it, and an error: there is no stack to show
        exit_error(s.reason or f"{path}: the manifest cannot be read")


@stack_group.command("verify", short_help="Check a stack's images against its manifest.")
@click.argument("stack")
@click.option("--repair", is_flag=True, help="Re-shoot the missing or corrupt shots on the rig, then queue the stack again.")
@config_option
@json_option
def stack_verify(stack, repair, config_file, as_json) -> None:
    """Check a stack's images against its manifest.

    Exit status 3 when shots are missing or corrupt (each is named; --repair re-shoots them), 0
    when the stack is sound (after a repair too), 2 when it cannot be read.
    """
    from rig.jobs.pipeline import enqueue_stack
    from rig.jobs.stacks import repair_stack, resolve_stack, verify_stack

    path = resolve_stack(_data_dir(config_file), stack)
    problems = verify_stack(path)
    repaired = []
    if problems and repair:
        with on_interrupt(f"the repair of {path} stopped; the stack is marked incomplete",
                          f"go on with: rig stack verify --repair {stack}" + (f" --config {config_file}" if config_file
                                                                               else "")):
            repair_stack(path, problems, config_file)
        with _queue(config_file) as q:
            enqueue_stack(q, path, requeue=True)
        repaired, problems = problems, verify_stack(path)
    if as_json:
        _echo_json({"stack": str(path), "ok": not problems, "repaired": [asdict(p) for p in repaired],
                    "problems": [asdict(p) for p in problems]})
    elif repaired:
        click.echo(f"{path}: re-shot {len([p for p in repaired if p.index >= 0])} shots and queued it again")
    if not problems:
        if not as_json:
            click.echo(f"{path}: OK")
        return
    hint = "re-shoot them with: rig stack verify --repair " + stack + (f" --config {config_file}" if config_file else "")
    exit_partial(f"{path}: {len(problems)} shots missing or corrupt" + (" after the repair" if repaired else ""),
                 [f"shot {p.index} {p.file or ''}: {p.problem}" for p in problems] + ([] if repaired else [hint]))
