"""`rig mission upload | download | verify | clear | fly` and `rig sim vehicle`: the commands that
talk MAVLink to a vehicle."""

from __future__ import annotations

import json
import math
import time
from datetime import datetime, timezone
from pathlib import Path

import click

from rig.cli.exit_codes import Interrupted, exit_partial, on_interrupt
from rig.cli.mission_cmds import mission_group
from rig.cli.progress import StageProgress
from rig.cli.params import FiniteFloat, POSITIVE_S
from rig.cli.root import main


def _link_options(f):
    f = click.option("--connect", "url", default="udpin:0.0.0.0:14550", show_default=True,
                     help="pymavlink address: udpin:HOST:PORT, udpout:HOST:PORT, tcp:HOST:PORT or /dev/ttyX,BAUD.")(f)
    f = click.option("--signing-key", type=click.Path(dir_okay=False), default=None,
                     help="MAVLink 2 signing key file (32 bytes or 64 hex digits).")(f)
    f = click.option("--item-timeout", type=POSITIVE_S, default=1.0, show_default=True,
                     help="Seconds to wait for the vehicle's next message before resending.")(f)
    f = click.option("--retries", type=click.IntRange(min=0), default=10, show_default=True,
                     help="Resends in a row without progress before giving up.")(f)
    f = click.option("--wait-heartbeat", type=POSITIVE_S, default=10.0, show_default=True,
                     help="Seconds to wait for the vehicle's heartbeat.")(f)
    f = click.option("--link-timeout", type=POSITIVE_S, default=3.0, show_default=True,
                     help="Seconds without any message from the vehicle before the link counts as lost "
                          "(a radio that drops bursts of packets may need more).")(f)
    return f


def _open(url: str, signing_key: str | None, wait_heartbeat: float, link_timeout: float):
    from missions.link import MavLink, read_signing_key

    link = MavLink(url, signing_key=read_signing_key(signing_key) if signing_key else None,
                   heartbeat_timeout_s=link_timeout)
    link.open(wait_heartbeat)
    return link


def _config(item_timeout: float, retries: int):
    from missions.transfer import TransferConfig

    return TransferConfig(item_timeout_s=item_timeout, retries=retries)


class _Bar:
    """A transfer's (done, total) progress as a `StageProgress` stage: a bar on a terminal, a few
    lines otherwise, nothing with -q (a tqdm bar of its own wrote its frames to a log, and with -q)."""

    def __init__(self, desc: str) -> None:
        self.stage = desc
        self.progress = StageProgress("mission", unit="item")

    def __call__(self, done: int, total: int) -> None:
        self.progress(self.stage, done, total)

    def close(self) -> None:
        self.progress.close()


@mission_group.command("upload", short_help="Upload a mission to the vehicle.")
@click.argument("mission_file", type=click.Path(exists=True, dir_okay=False))
@_link_options
def upload_cmd(mission_file, url, signing_key, item_timeout, retries, wait_heartbeat, link_timeout):
    """Upload MISSION_FILE (a mission YAML, planned here, a .plan, or a WPL file) to the vehicle.

    A mission file's geofence follows the mission, as QGroundControl sends it. A mission without
    one, and a WPL file, leave the vehicle's geofence as it is (`rig mission clear` removes it).
    """
    from missions.session import FENCE_FAILED_NOTE, UPLOAD_FAILED_NOTE, put_fence, upload

    items, fence = _items_to_send(mission_file)  # validated before the link is opened
    link = _open(url, signing_key, wait_heartbeat, link_timeout)
    bar = _Bar("upload")
    t0 = time.monotonic()
    fenced = None if fence is None else "the vehicle's geofence is left as it is (the mission has none)"
    try:
        with on_interrupt("the upload was cut short", UPLOAD_FAILED_NOTE):
            resends = upload(link, items, _config(item_timeout, retries), bar)
        if fence:
            with on_interrupt("the geofence upload was cut short", FENCE_FAILED_NOTE):
                fenced = put_fence(link, fence, _config(item_timeout, retries))
    finally:
        bar.close()
        link.close()
    click.echo(f"uploaded {len(items)} items in {time.monotonic() - t0:.2f} s ({resends} resends)"
               + (f"; {fenced}" if fenced else ""))


@mission_group.command("download", short_help="Download the vehicle's mission (WPL).")
@click.option("-o", "--out", "out", type=click.Path(dir_okay=False), required=True,
              help="Write the vehicle's mission here as a QGroundControl WPL file.")
@_link_options
def download_cmd(out, url, signing_key, item_timeout, retries, wait_heartbeat, link_timeout):
    """Download the vehicle's mission into a WPL file."""
    from missions.session import download
    from missions.wpl import wpl_text
    from rig.core.atomic import atomic_write_text

    _check_writable(out)  # before the transfer, not after it
    link = _open(url, signing_key, wait_heartbeat, link_timeout)
    bar = _Bar("download")
    try:
        with on_interrupt("the download was cut short", f"nothing was written to {out}; the vehicle's mission is unchanged"):
            items = download(link, _config(item_timeout, retries), bar)
    finally:
        bar.close()
        link.close()
    atomic_write_text(out, wpl_text(items))
    click.echo(f"downloaded {len(items)} items to {out}")


@mission_group.command("verify", short_help="Compare the vehicle's mission with a file.")
@click.argument("mission_file", type=click.Path(exists=True, dir_okay=False))
@_link_options
def verify_cmd(mission_file, url, signing_key, item_timeout, retries, wait_heartbeat, link_timeout):
    """Download the vehicle's mission (and the geofence, when MISSION_FILE has one) and compare them
    with MISSION_FILE item by item."""
    from missions.errors import MissionError
    from missions.mission_source import load_uploads
    from missions.session import verify

    items, fence = load_uploads(mission_file)
    link = _open(url, signing_key, wait_heartbeat, link_timeout)
    bar = _Bar("verify")
    try:
        with on_interrupt("the verify was cut short", "nothing was compared; the vehicle's mission is unchanged"):
            report = verify(link, items, _config(item_timeout, retries), bar)
            fenced = _verify_fence(link, fence, _config(item_timeout, retries))
    finally:
        bar.close()
        link.close()
    if not report.ok:
        raise MissionError(f"the vehicle's mission differs from {mission_file}: {report.summary()}")
    if fenced is not None and not fenced.ok:
        raise MissionError(f"the vehicle's geofence differs from {mission_file}'s: {fenced.summary()}")
    click.echo(f"verified: {report.summary()}" + ("" if fenced is None else f"; geofence: {fenced.summary()}"))


def _verify_fence(link, fence, config):
    """The geofence's verify report, or None when the mission file has no geofence to compare."""
    from missions.items import MAV_MISSION_TYPE_FENCE
    from missions.session import verify

    return verify(link, fence, config, mission_type=MAV_MISSION_TYPE_FENCE) if fence else None


@mission_group.command("clear", short_help="Remove the vehicle's mission and geofence.")
@_link_options
def clear_cmd(url, signing_key, item_timeout, retries, wait_heartbeat, link_timeout):
    """Remove the vehicle's mission and its geofence (as QGroundControl's clear does)."""
    from missions.session import clear, clear_fence

    link = _open(url, signing_key, wait_heartbeat, link_timeout)
    try:
        with on_interrupt("the clear was cut short", "the vehicle may still hold its mission: run `rig mission clear` "
                            "again, or `rig mission download` to see"):
            clear(link, _config(item_timeout, retries))
            fenced = clear_fence(link, _config(item_timeout, retries))
    finally:
        link.close()
    click.echo(f"mission cleared; {fenced}")


def _check_writable(out: str) -> None:
    """Refuse an output file whose folder cannot be written (or is a file), naming the file."""
    import os

    folder = Path(out).absolute().parent
    while not folder.exists():  # atomic_write_text creates the missing folders
        folder = folder.parent
    if not folder.is_dir() or not os.access(folder, os.W_OK | os.X_OK):
        raise click.BadParameter(f"cannot write {out}: {folder} is not a writable folder", param_hint="--out")


def _items_to_send(mission_file: str) -> tuple:
    """The mission and geofence items of `mission_file` for an upload (`load_uploads`), refusing an
    empty mission: uploading nothing clears the vehicle's mission, which `rig mission clear` does
    when that is what is meant."""
    from missions.mission_source import load_uploads

    items, fence = load_uploads(mission_file)
    if not items:
        raise click.BadParameter(f"{mission_file} holds no mission items; `rig mission clear` removes the "
                                 "vehicle's mission", param_hint="MISSION_FILE")
    return items, fence


@mission_group.command("fly", short_help="Fly a mission and geotag its photos.")
@click.argument("mission_file", type=click.Path(exists=True, dir_okay=False))
@click.option("--out", "out", type=click.Path(file_okay=False), required=True, help="The geotagged stack to write.")
@click.option("--photos", type=click.Path(exists=True, file_okay=False), required=True,
              help="Where the camera's photos are after the flight (its card).")
@click.option("--end", type=click.Choice(["rtl", "land"]), default="rtl", show_default=True,
              help="What the vehicle does after the last item, unless the mission ends with RTL or LAND.")
@click.option("--flight-timeout", type=POSITIVE_S, default=3600.0, show_default=True,
              help="Seconds from take-off to the end of the flight before rig gives up on it.")
@click.option("--fence-as-is", is_flag=True,
              help="Fly even if the vehicle does not enforce the mission's geofence (by default it is enabled "
                   "for the flight, or rig does not take off).")
@_link_options
def fly_cmd(mission_file, out, photos, end, flight_timeout, fence_as_is, url, signing_key, item_timeout, retries,
            wait_heartbeat, link_timeout):
    """Upload and verify MISSION_FILE, fly it, and geotag the photos into the stack OUT.

    A mission file's geofence must be enforced by the vehicle: one it keeps but does not act on
    (ArduPilot's FENCE_ENABLE 0, its default) is enabled for the flight (MAV_CMD_DO_FENCE_ENABLE),
    and rig does not take off when that fails, unless --fence-as-is.

    Exit status 3 when photos and triggers do not all match (each unmatched one is listed), or
    when the vehicle reported a geofence breach: the stack then keeps the photos taken until the
    vehicle's response (RTL by ArduPilot's default) and is marked incomplete.
    """
    from missions.errors import MissionError
    from missions.flight import FlightConfig, fly
    from missions.geotag import write_geotagged_stack
    from missions.session import put_fence, upload, verify

    target = Path(out)
    if target.exists() and (not target.is_dir() or any(target.iterdir())):  # before take-off, not after the flight
        raise click.BadParameter(f"{out} already exists and is not empty: the flight's stack needs a new folder",
                                 param_hint="--out")
    items, fence = _items_to_send(mission_file)
    link = _open(url, signing_key, wait_heartbeat, link_timeout)
    try:
        config = _config(item_timeout, retries)
        with on_interrupt("before take-off", "the vehicle was not armed; its mission may be the new one, partly "
                            "uploaded: `rig mission verify` before flying it"):
            upload(link, items, config)
            report = verify(link, items, config)
            if fence:
                put_fence(link, fence, config)
            fenced = _verify_fence(link, fence, config)
        if not report.ok:
            raise MissionError(f"not flying: the vehicle's mission differs from {mission_file}: {report.summary()}")
        if fenced is not None and not fenced.ok:
            raise MissionError(f"not flying: the vehicle's geofence differs from {mission_file}'s: {fenced.summary()}")
        with on_interrupt("during the flight, the ground link is closed",
                            "the vehicle goes on with its mission under its own failsafe (take over with the RC or a "
                            f"ground station); its photos stay on its card, nothing was written to {out}"):
            log = fly(link, FlightConfig(end=end, timeout_s=flight_timeout, enforce_fence=bool(fence) and not fence_as_is),
                      _tell_flight)
    finally:
        link.close()
    stamp = datetime.now(timezone.utc).strftime("%Y%m%dT%H%M%SZ")
    matching = write_geotagged_stack(out, log, sorted(Path(photos).iterdir()), f"{stamp}-{Path(mission_file).stem}",
                                     Path(mission_file).stem)
    click.echo(f"flew {mission_file}: {len(log.feedback)} triggers, {len(matching.matches)} geotagged photos in {out}"
               f" (ended with {log.ended_with})")
    breaches = [b.describe() for b in log.fence_breaches]
    problems = [f"photo {p.name}: no CAMERA_FEEDBACK matched it (not geotagged)" for p in matching.photos_without_feedback]
    problems += [f"trigger image {f.img_idx}: no photo on the card" for f in matching.feedback_without_photo]
    if breaches:
        cut = "cut short by" if log.cut_short else "flown through"
        exit_partial(f"stack {out} is incomplete: the survey was {cut} a geofence breach; its {len(matching.matches)} "
                     "geotagged photos are kept", breaches + problems[:20])
    if problems:
        exit_partial(f"stack {out} is incomplete: {len(matching.photos_without_feedback)} photos without feedback, "
                     f"{len(matching.feedback_without_photo)} triggers without a photo", problems[:20])
    click.echo(f"next: rig reconstruct {out}")


def _param_values(texts: tuple[str, ...]) -> dict[str, float]:
    out = {}
    for text in texts:
        name, sep, value = text.partition("=")
        try:
            number = float(value)
        except ValueError:
            number = math.nan
        if not sep or not name.strip() or not math.isfinite(number):
            raise click.BadParameter(f"expected NAME=VALUE with a finite number, got {text!r}", param_hint="--param")
        out[name.strip().upper()] = number
    return out


def _tell_flight(event: str, value: int) -> None:
    if event == "reached":
        click.echo(f"  reached {value}", err=True)
    elif event == "breach":
        click.secho(f"  geofence breach {value} reported by the vehicle: following its response", err=True, fg="yellow")


@main.group("sim", short_help="Simulated devices.")
def sim_group() -> None:
    """Simulated devices that speak the real protocols."""


def _floats(text: str | None, n: int, name: str) -> tuple[float, ...] | None:
    if text is None:
        return None
    try:
        values = tuple(float(v) for v in text.split(","))
    except ValueError:
        raise click.BadParameter(f"{name}: expected {n} comma-separated numbers, got {text!r}") from None
    if len(values) != n:
        raise click.BadParameter(f"{name}: expected {n} comma-separated numbers, got {len(values)}")
    return values


@sim_group.command("vehicle", short_help="A simulated MAVLink copter.")
@click.option("--connect", "url", default="udpout:127.0.0.1:14550", show_default=True,
              help="udpin:HOST:PORT (listen) or udpout:HOST:PORT (send to the ground station).")
@click.option("--home", default=None, help="LAT,LON,ALT_MSL of the vehicle's home (default: the sim's).")
@click.option("--time-scale", type=FiniteFloat(min=1.0), default=1.0, show_default=True,
              help="Simulated seconds per real second (>= 1).")
@click.option("--loss", type=FiniteFloat(0.0, 1.0, max_open=True), default=0.0, show_default=True,
              help="Datagram loss in both directions, a probability in [0, 1).")
@click.option("--duplicate", type=FiniteFloat(0.0, 1.0, max_open=True), default=0.0, show_default=True)
@click.option("--reorder", type=FiniteFloat(0.0, 1.0, max_open=True), default=0.0, show_default=True)
@click.option("--seed", type=int, default=0, show_default=True)
@click.option("--photos", type=click.Path(file_okay=False), default=None, help="The camera card: photos go here.")
@click.option("--field", "field_m", default="-10,-10,40,30", show_default=True,
              help="XMIN,YMIN,XMAX,YMAX of the grass field in metres east/north of home.")
@click.option("--truth", type=click.Path(dir_okay=False), default=None,
              help="On exit, write the true exposures and the field's cut fraction here (JSON).")
@click.option("--signing-key", type=click.Path(dir_okay=False), default=None)
@click.option("--duration", type=POSITIVE_S, default=None, help="Stop after this many real seconds.")
@click.option("--param", "param_values", multiple=True, metavar="NAME=VALUE",
              help="A starting parameter value, e.g. FENCE_ENABLE=1 to enforce the uploaded geofence (repeatable).")
def sim_vehicle_cmd(url, home, time_scale, loss, duplicate, reorder, seed, photos, field_m, truth, signing_key, duration,
                    param_values):
    """Run the simulated drone until Ctrl-C (exit status 130) or --duration (0)."""
    import numpy as np

    from missions.link import read_signing_key
    from missions.sim_autopilot import SimVehicleParams
    from missions.sim_field import make_grass_field
    from missions.items import valid_latlon_deg
    from missions.sim_vehicle import LinkFaults, SimVehicle, parse_sim_url
    from rig.core.atomic import atomic_write_text

    params = SimVehicleParams()
    if home is not None:
        lat, lon, alt = _floats(home, 3, "--home")
        if not (valid_latlon_deg(lat, lon) and math.isfinite(alt)):
            raise click.BadParameter(f"latitude {lat:g} / longitude {lon:g} out of range (-90..90, -180..180 degrees) "
                                     f"or altitude {alt:g} not finite", param_hint="--home")
        params = SimVehicleParams(home_lat_deg=lat, home_lon_deg=lon, home_alt_msl_m=alt)
    rng = np.random.default_rng(seed)
    field = None
    if photos is not None:
        Path(photos).mkdir(parents=True, exist_ok=True)
        field = make_grass_field(_floats(field_m, 4, "--field"), np.random.default_rng(seed + 1))
    try:
        parse_sim_url(url)
    except ValueError as exc:
        raise click.BadParameter(str(exc), param_hint="--connect") from None
    parameters = _param_values(param_values)
    faults = LinkFaults(loss, loss, duplicate, reorder)
    try:
        sim = SimVehicle(url, params=params, rng=rng, faults=faults,
                         time_scale=time_scale, field=field, photo_dir=photos,
                         signing_key=read_signing_key(signing_key) if signing_key else None, parameters=parameters)
    except ValueError as exc:
        raise click.BadParameter(str(exc), param_hint="--param") from None
    t0 = time.monotonic()
    interrupted = False
    with sim:
        try:
            click.echo(f"sim vehicle on {url} (port {sim.port}); Ctrl-C to stop", err=True)
            while duration is None or time.monotonic() - t0 < duration:
                time.sleep(0.2)
        except KeyboardInterrupt:
            interrupted = True
    if truth is not None:
        shots = [{"img_idx": s.img_idx, "time_s": s.time_s, "world_T_cam": s.world_T_cam.tolist()} for s in sim.sim_shots]
        atomic_write_text(truth, json.dumps({"frame": "ENU at the true home", "home": [params.home_lat_deg,
                          params.home_lon_deg, params.home_alt_msl_m], "cut_fraction": None if field is None
                          else field.cut_fraction, "shots": shots}, indent=1))
    click.echo(f"sim vehicle stopped{' (Ctrl-C)' if interrupted else ''}: {len(sim.sim_shots)} photos"
               + (f", truth in {truth}" if truth else ""), err=True)
    if interrupted:
        raise Interrupted()
