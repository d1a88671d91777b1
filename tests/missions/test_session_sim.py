"""The real link and transfer code against the simulated vehicle on UDP loopback: clean and lossy
links, and the failures a user must hear about (rejection, silence, a dropped link, signing)."""

from __future__ import annotations

import os
import time

import pytest
from mission_testkit import FAST, many_items

from missions.errors import LinkLost, LinkTimeout
from missions.link import LinkOpenError, MavLink, parse_connect_url, read_signing_key
from missions.session import UPLOAD_FAILED_NOTE, clear, download, upload, verify
from missions.sim_autopilot import SimVehicleParams
from missions.sim_vehicle import LinkFaults
from missions.transfer import MissionRejected, MissionResult, TransferConfig
from missions.verify import compare_items

PARAMS = SimVehicleParams()


def link_to(sim, **kw) -> MavLink:
    link = MavLink(f"udpout:127.0.0.1:{sim.port}", **kw)
    link.open(5.0)
    return link


@pytest.mark.parametrize("faults", [LinkFaults(), LinkFaults(0.2, 0.2), LinkFaults(0.1, 0.1, duplicate=0.1, reorder=0.1)],
                         ids=["clean", "loss20", "dup-reorder"])
def test_upload_then_verify(start_sim, faults):
    sim = start_sim(faults=faults)
    items = many_items(PARAMS, 60)
    with link_to(sim) as link:
        seen = []
        upload(link, items, TransferConfig(**FAST), lambda done, total: seen.append((done, total)))
        assert seen[-1] == (61, 61) and [d for d, _ in seen] == sorted(d for d, _ in seen)
        assert compare_items(items, sim.sim_mission).ok
        report = verify(link, items, TransferConfig(**FAST))
        assert report.ok, report.summary()
        assert report.n_actual == 60 and report.home_set_by_vehicle
        clear(link, TransferConfig(**FAST))
        assert download(link, TransferConfig(**FAST)) == []


def test_download_rewrites_home_as_ardupilot_does(start_sim):
    sim = start_sim()
    items = many_items(PARAMS, 10)
    with link_to(sim) as link:
        upload(link, items, TransferConfig(**FAST))
        got = download(link, TransferConfig(**FAST))
    assert compare_items(items[1:], got[1:]).ok
    assert got[0].lat_deg == pytest.approx(PARAMS.home_lat_deg, abs=1e-7) and got[0].z == PARAMS.home_alt_msl_m


def test_rejected_item_is_named_and_the_old_mission_kept(start_sim):
    sim = start_sim()
    old = many_items(PARAMS, 8)
    with link_to(sim) as link:
        upload(link, old, TransferConfig(**FAST))
        sim.server.sim_reject[5] = MissionResult.INVALID_PARAM7
        with pytest.raises(MissionRejected) as err:
            upload(link, many_items(PARAMS, 20), TransferConfig(**FAST))
    assert err.value.result == MissionResult.INVALID_PARAM7 and err.value.seq == 5
    assert "item 5" in str(err.value) and "INVALID_PARAM7" in str(err.value) and UPLOAD_FAILED_NOTE in str(err.value)
    assert compare_items(old, sim.sim_mission).ok  # all-or-nothing on this vehicle


def test_unsupported_command_is_rejected_by_the_vehicle(start_sim):
    sim = start_sim()
    items = many_items(PARAMS, 6)
    items[4] = type(items[4])(seq=4, command=31000)  # a user command the vehicle does not know
    with link_to(sim) as link, pytest.raises(MissionRejected, match="UNSUPPORTED.*item 4|item 4.*UNSUPPORTED"):
        upload(link, items, TransferConfig(**FAST))


def test_too_many_items_is_no_space(start_sim):
    sim = start_sim(max_items=30)
    with link_to(sim) as link, pytest.raises(MissionRejected, match="NO_SPACE"):
        upload(link, many_items(PARAMS, 40), TransferConfig(**FAST))


def test_vehicle_that_never_answers(start_sim):
    sim = start_sim()
    sim.server.sim_ignore_protocol = True
    with link_to(sim) as link, pytest.raises(LinkTimeout) as err:
        upload(link, many_items(PARAMS, 10), TransferConfig(item_timeout_s=0.05, retries=3))
    assert "stopped answering" in str(err.value) and "MISSION_COUNT" in str(err.value)
    assert UPLOAD_FAILED_NOTE in str(err.value)


def test_link_lost_mid_upload(start_sim):
    sim = start_sim()
    old = many_items(PARAMS, 8)
    with link_to(sim, heartbeat_timeout_s=0.6) as link:
        upload(link, old, TransferConfig(**FAST))
        sim.sim_drop_link_after_item = 12
        with pytest.raises(LinkLost) as err:
            upload(link, many_items(PARAMS, 40), TransferConfig(item_timeout_s=0.05, retries=1000))
    text = str(err.value)
    assert "no message from it for" in text and "stopped at item 1" in text and UPLOAD_FAILED_NOTE in text
    assert compare_items(old, sim.sim_mission).ok


def test_the_transfer_proves_the_link_when_heartbeats_are_lost(start_sim):
    """A vehicle whose heartbeats stop coming (a lossy radio dropping them) while it answers the
    transfer is not lost: its mission messages prove the link. The heartbeat is due every 30 s
    here and the link's limit is 0.6 s, so a link that counted only heartbeats would be lost."""
    sim = start_sim(heartbeat_interval_s=30.0, faults=LinkFaults(0.2, 0.2))
    items = many_items(PARAMS, 300)
    with link_to(sim, heartbeat_timeout_s=0.6) as link:
        t0 = time.monotonic()
        upload(link, items, TransferConfig(item_timeout_s=0.05, retries=50))
        took_s = time.monotonic() - t0
    assert compare_items(items, sim.sim_mission).ok
    assert took_s > 1.5, f"the upload took {took_s:.2f} s, too short to outlast the 0.6 s limit"


def test_no_vehicle_and_bad_urls(tmp_path):
    with pytest.raises(LinkTimeout, match="no vehicle heartbeat"):
        MavLink("udpin:127.0.0.1:0").open(0.3)
    for bad in ("udp:127.0.0.1", "bluetooth:x", "/dev/ttyUSB0,fast"):
        with pytest.raises(LinkOpenError, match="--connect"):
            parse_connect_url(bad)
    assert parse_connect_url("/dev/ttyACM0,115200").baud == 115200
    key = tmp_path / "key"
    key.write_bytes(b"short")
    with pytest.raises(LinkOpenError, match="32 raw bytes"):
        read_signing_key(key)


def test_signed_link(start_sim, tmp_path):
    secret = os.urandom(32)
    (tmp_path / "key.hex").write_text(secret.hex() + "\n")
    sim = start_sim(signing_key=secret)
    items = many_items(PARAMS, 10)
    with link_to(sim, signing_key=read_signing_key(tmp_path / "key.hex")) as link:
        upload(link, items, TransferConfig(**FAST))
        assert verify(link, items, TransferConfig(**FAST)).ok
    with link_to(sim) as unsigned, pytest.raises(LinkTimeout) as err:  # the vehicle drops unsigned messages
        upload(unsigned, items, TransferConfig(item_timeout_s=0.05, retries=2))
    assert "the vehicle signs its messages (MAVLink 2 signing) and ignores unsigned ones: give --signing-key" \
        in str(err.value), err.value  # it said only 'stopped answering at MISSION_COUNT'
    silent = start_sim()
    silent.server.sim_ignore_protocol = True
    with link_to(silent) as plain, pytest.raises(LinkTimeout) as err:  # unsigned and silent: no signing hint
        upload(plain, items, TransferConfig(item_timeout_s=0.05, retries=2))
    assert "stopped answering" in str(err.value) and "signs" not in str(err.value)
    with pytest.raises(LinkTimeout, match="is the key right"):  # its heartbeats fail our signature check
        MavLink(f"udpout:127.0.0.1:{sim.port}", signing_key=os.urandom(32)).open(0.5)


def test_interrupted_upload_is_cancelled_on_the_vehicle(start_sim):
    """Ctrl-C mid-upload: MISSION_ACK(OPERATION_CANCELLED) goes out, the vehicle drops the partial
    upload and keeps its mission."""
    sim = start_sim()
    old = many_items(PARAMS, 8)

    def interrupt(done: int, total: int) -> None:
        if done == 10:
            raise KeyboardInterrupt

    with link_to(sim) as link:
        upload(link, old, TransferConfig(**FAST))
        with pytest.raises(KeyboardInterrupt):
            upload(link, many_items(PARAMS, 30), TransferConfig(**FAST), interrupt)
        # the cancel went out before the download's requests, on one ordered loopback socket
        assert compare_items(old, download(link, TransferConfig(**FAST)), home_set_by_vehicle=True).ok
    assert not sim.server.receiving and sim.server.last_abort == "cancelled by the ground station"
