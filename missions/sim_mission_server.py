"""The vehicle side of the MAVLink mission protocol, for the simulated vehicle: it drives uploads by
requesting each item (re-requesting on its own timeout), stages them and replaces its mission only
when the last one arrived (PX4's all-or-nothing upload), answers downloads and clears, and checks
each item's frame and command as an autopilot would. It keeps a mission and a geofence, each
transferred with its own MAV_MISSION_TYPE as ArduPilot 4 and PX4 do (rally points are refused
as unsupported); a fence's polygon vertices must agree on their count (param1) as ArduPilot's do,
and a fence downloads as ArduPilot's does: count and position only (autocontinue 0).

Like ArduPilot it keeps item 0 of the mission as the home position and rewrites it on download. Test hooks
(`sim_reject` with `sim_reject_type`, `sim_ignore_protocol`, `sim_on_item`) make it reject an item, stay silent, or trigger
a link drop mid-upload.
"""

from __future__ import annotations

import logging
from collections.abc import Callable

from missions.items import MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION, MAV_MISSION_TYPE_FENCE, MAV_MISSION_TYPE_MISSION, \
    MissionItem
from missions.link import mavlink
from missions.transfer import MissionResult, item_from_msg, item_to_msg

logger = logging.getLogger(__name__)

SUPPORTED_FRAMES = {0, 2, 3, 5, 6}  # GLOBAL, MISSION, GLOBAL_RELATIVE_ALT and their _INT forms
SUPPORTED_COMMANDS = {16, 17, 19, 20, 21, 22, 115, 177, 178, 183, 201, 203, 206, 2000, 2001}
FENCE_COMMANDS = {MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION, 5002}  # polygon vertices: inclusion, exclusion
MAV_MISSION_TYPE_ALL = 255
TYPES = (MAV_MISSION_TYPE_MISSION, MAV_MISSION_TYPE_FENCE)


class MissionServer:
    """Holds the vehicle's mission. `send(msg, target)` emits a message; `clock()` is wall time."""

    def __init__(self, send: Callable[[object], None], clock: Callable[[], float], home_item: Callable[[], MissionItem],
                 max_items: int = 1000, request_timeout_s: float = 0.3, retries: int = 10) -> None:
        self.send = send
        self.clock = clock
        self.home_item = home_item
        self.max_items = max_items
        self.request_timeout_s = request_timeout_s
        self.retries = retries
        self.stored: dict[int, tuple[MissionItem, ...]] = {t: () for t in TYPES}
        self.generation = 0  # bumped on every accepted upload or clear
        self.sim_reject: dict[int, MissionResult] = {}
        self.sim_reject_type: int | None = None  # sim_reject applies to uploads of this mission type only (None: all)
        self.sim_ignore_protocol = False
        self.sim_on_item: Callable[[int], None] | None = None
        self._rx: dict[int, MissionItem] | None = None
        self._rx_type = MAV_MISSION_TYPE_MISSION
        self._rx_count = 0
        self._rx_peer = (0, 0)
        self._rx_deadline = 0.0
        self._rx_retries = 0
        self._last_complete: tuple[tuple[int, int], int] | None = None
        self.last_abort: str | None = None  # why the last upload was abandoned (for tests and logs)

    @property
    def receiving(self) -> bool:
        return self._rx is not None

    @property
    def mission(self) -> tuple[MissionItem, ...]:
        return self.stored[MAV_MISSION_TYPE_MISSION]

    @property
    def fence(self) -> tuple[MissionItem, ...]:
        return self.stored[MAV_MISSION_TYPE_FENCE]

    # -- messages --------------------------------------------------------------------------------
    def handle(self, msg) -> None:
        if self.sim_ignore_protocol:
            return
        kind = msg.get_type()
        peer = (msg.get_srcSystem(), msg.get_srcComponent())
        mtype = int(getattr(msg, "mission_type", MAV_MISSION_TYPE_MISSION))
        if kind == "MISSION_CLEAR_ALL" and mtype == MAV_MISSION_TYPE_ALL:
            self._abort("cleared")
            self.stored = {t: () for t in TYPES}
            self.generation += 1
            self._ack(peer, MissionResult.ACCEPTED, mtype)
            return
        if mtype not in TYPES:
            if kind in ("MISSION_COUNT", "MISSION_REQUEST_LIST", "MISSION_CLEAR_ALL"):
                self._ack(peer, MissionResult.UNSUPPORTED, mtype)
            return
        if kind == "MISSION_COUNT":
            self._on_count(peer, int(msg.count), mtype)
        elif kind in ("MISSION_ITEM_INT", "MISSION_ITEM"):
            self._on_item(peer, msg, mtype)
        elif kind == "MISSION_REQUEST_LIST":
            self.send(mavlink.MAVLink_mission_count_message(peer[0], peer[1], len(self.stored[mtype]), mtype))
        elif kind in ("MISSION_REQUEST_INT", "MISSION_REQUEST"):
            self._on_request(peer, int(msg.seq), mtype)
        elif kind == "MISSION_CLEAR_ALL":
            if self._rx_type == mtype:
                self._abort("cleared")
            self.stored[mtype] = ()
            self.generation += 1
            self._ack(peer, MissionResult.ACCEPTED, mtype)
        elif kind == "MISSION_ACK" and self.receiving and peer == self._rx_peer:
            if msg.type == MissionResult.OPERATION_CANCELLED:
                self._abort("cancelled by the ground station")

    def _on_count(self, peer: tuple[int, int], count: int, mtype: int) -> None:
        if self.receiving and peer == self._rx_peer and count == self._rx_count and mtype == self._rx_type:
            if not self._rx:
                self._request(0)  # our first request was lost: the GCS repeats its count
            return  # otherwise a duplicate of the count that started this upload
        self._abort("restarted by a new MISSION_COUNT")
        self._rx_type = mtype
        if count > self.max_items:
            self._ack(peer, MissionResult.NO_SPACE, mtype)
            return
        if count == 0:
            self._commit(peer, {}, 0)
            return
        self._rx, self._rx_count, self._rx_peer = {}, count, peer
        self._rx_retries = self.retries
        self._request(0)

    def _on_item(self, peer: tuple[int, int], msg, mtype: int) -> None:
        seq = int(msg.seq)
        if not self.receiving or peer != self._rx_peer or mtype != self._rx_type:
            if self._last_complete == (peer, seq + 1, mtype):
                self._ack(peer, MissionResult.ACCEPTED, mtype)  # our final ACK was lost: the GCS resent its last item
            return
        expected = len(self._rx)
        if seq != expected:
            return  # a duplicate or out of order: the request for `expected` stands
        if self.sim_on_item is not None:
            self.sim_on_item(seq)
        rejected = self.sim_reject.get(seq) if self.sim_reject_type in (None, mtype) else None
        result = rejected or (self._check(msg) if mtype == MAV_MISSION_TYPE_MISSION
                              else self._check_fence(msg, self._rx_count))
        if result is not None:
            self._abort(f"item {seq} rejected ({result.name})")
            self._ack(peer, result, mtype)
            return
        self._rx[seq] = item_from_msg(msg)
        self._rx_retries = self.retries
        if len(self._rx) == self._rx_count:
            self._commit(peer, self._rx, self._rx_count)
        else:
            self._request(seq + 1)

    def _on_request(self, peer: tuple[int, int], seq: int, mtype: int) -> None:
        items = self.stored[mtype]
        if not 0 <= seq < len(items):
            self._ack(peer, MissionResult.INVALID_SEQUENCE, mtype)
            return
        item = self.home_item() if seq == 0 and mtype == MAV_MISSION_TYPE_MISSION else items[seq]
        if mtype == MAV_MISSION_TYPE_FENCE:  # ArduPilot keeps a vertex's count and position only, and sends those
            item = MissionItem(seq=item.seq, command=item.command, frame=0, current=0, autocontinue=0,
                               param1=item.param1, x=item.x, y=item.y, mission_type=mtype)
        self.send(item_to_msg(item, peer))

    # -- internals -------------------------------------------------------------------------------
    @staticmethod
    def _check(msg) -> MissionResult | None:
        if msg.frame not in SUPPORTED_FRAMES:
            return MissionResult.UNSUPPORTED_FRAME
        if msg.command not in SUPPORTED_COMMANDS:
            return MissionResult.UNSUPPORTED
        if msg.frame in (0, 3, 5, 6) and msg.command in (16, 17, 19, 21, 22):
            lat, lon = (msg.x, msg.y) if msg.get_type() == "MISSION_ITEM_INT" else (msg.x * 1e7, msg.y * 1e7)
            if not -90e7 <= lat <= 90e7:
                return MissionResult.INVALID_PARAM5_X
            if not -180e7 <= lon <= 180e7:
                return MissionResult.INVALID_PARAM6_Y
        return None

    @staticmethod
    def _check_fence(msg, count: int) -> MissionResult | None:
        """A fence item as ArduPilot's AC_PolyFence checks it: a polygon vertex in a global frame,
        its polygon's vertex count (param1) at least 3 and within the upload."""
        if msg.command not in FENCE_COMMANDS:
            return MissionResult.UNSUPPORTED
        if msg.frame not in (0, 3, 5, 6):
            return MissionResult.UNSUPPORTED_FRAME
        if not 3 <= msg.param1 <= count:
            return MissionResult.INVALID_PARAM1
        return None

    def _commit(self, peer: tuple[int, int], items: dict[int, MissionItem], count: int) -> None:
        mtype = self._rx_type
        self.stored[mtype] = tuple(items[s] for s in range(count))
        self.generation += 1
        self._rx = None
        self._last_complete = (peer, count, mtype)
        logger.info("sim vehicle: %s of %d items accepted", "mission" if mtype == MAV_MISSION_TYPE_MISSION else "fence",
                    count)
        self._ack(peer, MissionResult.ACCEPTED, mtype)

    def _abort(self, why: str) -> None:
        if self._rx is not None:
            self.last_abort = why
            logger.info("sim vehicle: upload of %d items abandoned after %d: %s", self._rx_count, len(self._rx), why)
        self._rx = None

    def _request(self, seq: int) -> None:
        self._rx_deadline = self.clock() + self.request_timeout_s
        self.send(mavlink.MAVLink_mission_request_int_message(self._rx_peer[0], self._rx_peer[1], seq,
                                                              self._rx_type))

    def _ack(self, peer: tuple[int, int], result: MissionResult, mission_type: int = MAV_MISSION_TYPE_MISSION) -> None:
        self.send(mavlink.MAVLink_mission_ack_message(peer[0], peer[1], int(result), mission_type))

    def tick(self) -> None:
        """Re-request the awaited item on timeout; give up (ACK OPERATION_CANCELLED) after the retries."""
        if self._rx is None or self.sim_ignore_protocol or self.clock() < self._rx_deadline:
            return
        if self._rx_retries <= 0:
            peer = self._rx_peer
            self._abort("the ground station stopped sending")
            self._ack(peer, MissionResult.OPERATION_CANCELLED, self._rx_type)
            return
        self._rx_retries -= 1
        self._request(len(self._rx))
