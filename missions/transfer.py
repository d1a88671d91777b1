"""The ground side of the MAVLink mission protocol as explicit state machines (no I/O, no clock):
upload (MISSION_COUNT, then one MISSION_ITEM_INT per vehicle request), download (MISSION_REQUEST_LIST,
then requests for each missing seq, buffering items that arrive out of order) and clear.

Each machine is fed `on_message(msg, now)` and `on_tick(now)` and returns the messages to send, so
tests drive resends and timeouts with a fake time and `missions.session` runs them over a link. The
retry counter resets whenever the transfer makes progress; every MAV_MISSION_RESULT of a MISSION_ACK
becomes a `MissionRejected` naming the result and the item; giving up or cancelling sends
MISSION_ACK(OPERATION_CANCELLED) so the vehicle drops the partial transfer.
"""

from __future__ import annotations

import enum
import logging
from dataclasses import dataclass

from missions.errors import LinkTimeout, MissionError
from missions.items import MAV_MISSION_TYPE_FENCE, MAV_MISSION_TYPE_MISSION, MissionItem, check_sequence
from missions.link import mavlink

logger = logging.getLogger(__name__)


class MissionResult(enum.IntEnum):
    """MAV_MISSION_RESULT (common.xml), the type field of MISSION_ACK."""

    ACCEPTED = 0
    ERROR = 1
    UNSUPPORTED_FRAME = 2
    UNSUPPORTED = 3
    NO_SPACE = 4
    INVALID = 5
    INVALID_PARAM1 = 6
    INVALID_PARAM2 = 7
    INVALID_PARAM3 = 8
    INVALID_PARAM4 = 9
    INVALID_PARAM5_X = 10
    INVALID_PARAM6_Y = 11
    INVALID_PARAM7 = 12
    INVALID_SEQUENCE = 13
    DENIED = 14
    OPERATION_CANCELLED = 15


RESULT_TEXT = {
    MissionResult.ACCEPTED: "accepted",
    MissionResult.ERROR: "generic error (the vehicle gave no reason)",
    MissionResult.UNSUPPORTED_FRAME: "the item's coordinate frame is not supported",
    MissionResult.UNSUPPORTED: "the command is not supported",
    MissionResult.NO_SPACE: "the mission has more items than the vehicle can store",
    MissionResult.INVALID: "one of the parameters has an invalid value",
    MissionResult.INVALID_PARAM1: "param1 has an invalid value",
    MissionResult.INVALID_PARAM2: "param2 has an invalid value",
    MissionResult.INVALID_PARAM3: "param3 has an invalid value",
    MissionResult.INVALID_PARAM4: "param4 has an invalid value",
    MissionResult.INVALID_PARAM5_X: "x / latitude has an invalid value",
    MissionResult.INVALID_PARAM6_Y: "y / longitude has an invalid value",
    MissionResult.INVALID_PARAM7: "z / altitude has an invalid value",
    MissionResult.INVALID_SEQUENCE: "an item arrived out of sequence",
    MissionResult.DENIED: "the vehicle denies mission changes now (armed or busy?)",
    MissionResult.OPERATION_CANCELLED: "the vehicle cancelled the transfer",
}


class MissionRejected(RuntimeError, MissionError):
    """The vehicle answered a transfer with a MISSION_ACK other than ACCEPTED."""

    def __init__(self, message: str, result: MissionResult, seq: int | None) -> None:
        super().__init__(message)
        self.result = result
        self.seq = seq


class TransferCancelled(RuntimeError, MissionError):
    """The transfer was cancelled on our side."""


@dataclass(frozen=True, slots=True)
class TransferConfig:
    """Timeouts of one transfer. `item_timeout_s`: how long to wait for the vehicle's next message
    before resending; `retries`: resends in a row without progress before giving up (reset on
    progress); `total_timeout_s`: the whole transfer (None: 10 s plus 4 item timeouts per item)."""

    item_timeout_s: float = 1.0
    retries: int = 10
    total_timeout_s: float | None = None

    def __post_init__(self) -> None:
        if not self.item_timeout_s > 0:
            raise MissionError(f"item_timeout_s must be > 0, got {self.item_timeout_s}")
        if self.retries < 0:
            raise MissionError(f"retries must be >= 0, got {self.retries}")
        if self.total_timeout_s is not None and not self.total_timeout_s > 0:
            raise MissionError(f"total_timeout_s must be > 0, got {self.total_timeout_s}")

    def total_for(self, n_items: int) -> float:
        return self.total_timeout_s if self.total_timeout_s is not None else 10.0 + 4 * self.item_timeout_s * n_items


class Step(enum.Enum):
    """Where a transfer is."""

    SEND_COUNT = "send_count"          # upload: MISSION_COUNT sent, waiting for the first request
    SEND_ITEMS = "send_items"          # upload: answering requests, waiting for the next one or the ACK
    REQUEST_LIST = "request_list"      # download: MISSION_REQUEST_LIST sent, waiting for MISSION_COUNT
    REQUEST_ITEMS = "request_items"    # download: requesting the missing items
    WAIT_ACK = "wait_ack"              # clear: MISSION_CLEAR_ALL sent
    DONE = "done"
    FAILED = "failed"


def item_to_msg(item: MissionItem, target: tuple[int, int]) -> "mavlink.MAVLink_mission_item_int_message":
    return mavlink.MAVLink_mission_item_int_message(
        target[0], target[1], item.seq, item.frame, item.command, item.current, item.autocontinue, item.param1,
        item.param2, item.param3, item.param4, item.x, item.y, item.z, item.mission_type)


def item_from_msg(msg) -> MissionItem:
    """MissionItem from a MISSION_ITEM_INT (or a legacy float MISSION_ITEM, converted to 1e7 degrees)."""
    x, y = msg.x, msg.y
    if msg.get_type() == "MISSION_ITEM":
        x, y = int(round(x * 1e7)), int(round(y * 1e7))
    return MissionItem(seq=msg.seq, command=msg.command, frame=msg.frame, current=msg.current,
                       autocontinue=msg.autocontinue, param1=float(msg.param1), param2=float(msg.param2),
                       param3=float(msg.param3), param4=float(msg.param4), x=int(x), y=int(y), z=float(msg.z),
                       mission_type=getattr(msg, "mission_type", MAV_MISSION_TYPE_MISSION))


def _ack(target: tuple[int, int], result: MissionResult, mission_type: int):
    return mavlink.MAVLink_mission_ack_message(target[0], target[1], int(result), mission_type)


def _result(value: int) -> MissionResult:
    try:
        return MissionResult(value)
    except ValueError:
        return MissionResult.ERROR


class TransferMachine:
    """Shared bookkeeping: step, deadlines, retries, outcome."""

    kind = "transfer"

    def __init__(self, target: tuple[int, int], config: TransferConfig, mission_type: int) -> None:
        self.target = target
        self.config = config
        self.mission_type = mission_type
        if mission_type == MAV_MISSION_TYPE_FENCE:  # its messages name what is transferred
            self.kind = self.kind.replace("mission", "geofence")
        self.step: Step | None = None
        self.error: MissionError | None = None
        self.retries_left = config.retries
        self.deadline = float("inf")
        self.total_deadline = float("inf")
        self.resends = 0

    @property
    def done(self) -> bool:
        return self.step in (Step.DONE, Step.FAILED)

    def _arm_timer(self, now: float, progressed: bool) -> None:
        self.deadline = now + self.config.item_timeout_s
        if progressed:
            self.retries_left = self.config.retries

    def _fail(self, error: MissionError, cancel: bool) -> list:
        self.step = Step.FAILED
        self.error = error
        logger.info("%s failed: %s", self.kind, error)
        return [_ack(self.target, MissionResult.OPERATION_CANCELLED, self.mission_type)] if cancel else []

    def _mine(self, msg) -> bool:
        return getattr(msg, "mission_type", MAV_MISSION_TYPE_MISSION) == self.mission_type

    def cancel(self) -> list:
        """Stop now, telling the vehicle to drop the partial transfer."""
        if self.done:
            return []
        return self._fail(TransferCancelled(f"{self.kind} cancelled at {self.where()}"), cancel=True)

    def where(self) -> str:
        return str(self.step.value if self.step else "start")

    def on_tick(self, now: float) -> list:
        """Resend or give up when a timeout has passed."""
        if self.done:
            return []
        if now >= self.total_deadline:
            return self._fail(LinkTimeout(f"{self.kind} timed out after {self.config.total_for(self.n_expected)} s at "
                                          f"{self.where()}"), cancel=True)
        if now < self.deadline:
            return []
        if self.retries_left <= 0:
            return self._fail(LinkTimeout(
                f"{self.kind}: the vehicle stopped answering at {self.where()} ({self.config.retries} resends "
                f"{self.config.item_timeout_s} s apart got no reply)"), cancel=True)
        self.retries_left -= 1
        self.resends += 1
        self._arm_timer(now, progressed=False)
        return self._resend()

    n_expected = 0

    def _resend(self) -> list:  # pragma: no cover - every machine overrides it
        raise NotImplementedError


class UploadMachine(TransferMachine):
    """Upload `items` (validated first). Progress: (items sent so far + final ACK, len(items) + 1)."""

    kind = "mission upload"

    def __init__(self, items: list[MissionItem] | tuple[MissionItem, ...], target: tuple[int, int],
                 config: TransferConfig = TransferConfig()) -> None:
        check_sequence(items)
        mission_type = items[0].mission_type if items else MAV_MISSION_TYPE_MISSION
        super().__init__(target, config, mission_type)
        self.items = tuple(items)
        self.n_expected = len(self.items)
        self.highest_sent = -1
        self.last_sent: int | None = None

    @property
    def progress(self) -> tuple[int, int]:
        acked = 1 if self.step == Step.DONE else 0
        return self.highest_sent + 1 + acked, len(self.items) + 1

    def where(self) -> str:
        if self.step == Step.SEND_COUNT:
            return f"MISSION_COUNT ({len(self.items)} items), before the first request"
        if self.step == Step.SEND_ITEMS:
            return f"item {self.last_sent} of {len(self.items)} ({self.highest_sent + 1} sent)"
        return super().where()

    def start(self, now: float) -> list:
        self.step = Step.SEND_COUNT
        self.total_deadline = now + self.config.total_for(len(self.items))
        self._arm_timer(now, progressed=True)
        return [self._count()]

    def _count(self):
        return mavlink.MAVLink_mission_count_message(self.target[0], self.target[1], len(self.items), self.mission_type)

    def _resend(self) -> list:
        if self.step == Step.SEND_COUNT or self.last_sent is None:
            return [self._count()]
        return [item_to_msg(self.items[self.last_sent], self.target)]

    def on_message(self, msg, now: float) -> list:
        if self.done or not self._mine(msg):
            return []
        kind = msg.get_type()
        if kind in ("MISSION_REQUEST_INT", "MISSION_REQUEST"):
            seq = msg.seq
            if not 0 <= seq < len(self.items):
                return self._fail(MissionRejected(
                    f"{self.kind}: the vehicle requested item {seq} of a {len(self.items)}-item mission",
                    MissionResult.INVALID_SEQUENCE, seq), cancel=True)
            progressed = seq > self.highest_sent
            self.highest_sent = max(self.highest_sent, seq)
            self.last_sent = seq
            self.step = Step.SEND_ITEMS
            self._arm_timer(now, progressed)
            return [item_to_msg(self.items[seq], self.target)]
        if kind == "MISSION_ACK" and self.step in (Step.SEND_COUNT, Step.SEND_ITEMS):
            result = _result(msg.type)
            if result == MissionResult.ACCEPTED:
                if self.highest_sent == -1 and self.items:
                    return []  # a late ACK of an earlier transfer: nothing was requested yet
                if self.highest_sent == len(self.items) - 1:
                    self.step = Step.DONE
                    return []
                return self._fail(MissionRejected(
                    f"{self.kind}: the vehicle acknowledged after {self.highest_sent + 1} of {len(self.items)} "
                    "items (it may hold a partial mission)", MissionResult.ERROR, self.highest_sent + 1), cancel=False)
            seq = self.last_sent
            at = f"item {seq} (command {self.items[seq].command})" if seq is not None else "MISSION_COUNT"
            return self._fail(MissionRejected(
                f"{self.kind} rejected at {at}: {result.name}: {RESULT_TEXT[result]}", result, seq), cancel=False)
        return []


class DownloadMachine(TransferMachine):
    """Download the vehicle's mission; `items` holds it once `step` is DONE."""

    kind = "mission download"

    def __init__(self, target: tuple[int, int], config: TransferConfig = TransferConfig(),
                 mission_type: int = MAV_MISSION_TYPE_MISSION) -> None:
        super().__init__(target, config, mission_type)
        self.count: int | None = None
        self.received: dict[int, MissionItem] = {}
        self.items: list[MissionItem] = []

    @property
    def progress(self) -> tuple[int, int]:
        total = (self.count or 0) + 1
        return len(self.received) + (1 if self.step == Step.DONE else 0), total

    def where(self) -> str:
        if self.step == Step.REQUEST_LIST:
            return "MISSION_REQUEST_LIST, before the count"
        if self.step == Step.REQUEST_ITEMS:
            return f"item {self._missing()} of {self.count} ({len(self.received)} received)"
        return super().where()

    def start(self, now: float) -> list:
        self.step = Step.REQUEST_LIST
        self.total_deadline = now + self.config.total_for(0)
        self._arm_timer(now, progressed=True)
        return [self._request_list()]

    def _request_list(self):
        return mavlink.MAVLink_mission_request_list_message(self.target[0], self.target[1], self.mission_type)

    def _missing(self) -> int:
        return next(seq for seq in range(self.count or 0) if seq not in self.received)

    def _request_missing(self):
        return mavlink.MAVLink_mission_request_int_message(self.target[0], self.target[1], self._missing(),
                                                           self.mission_type)

    def _resend(self) -> list:
        return [self._request_list()] if self.step == Step.REQUEST_LIST else [self._request_missing()]

    def _finish(self) -> list:
        self.items = [self.received[s] for s in range(self.count or 0)]
        self.step = Step.DONE
        return [_ack(self.target, MissionResult.ACCEPTED, self.mission_type)]

    def on_message(self, msg, now: float) -> list:
        if self.done or not self._mine(msg):
            return []
        kind = msg.get_type()
        if kind == "MISSION_COUNT" and self.step == Step.REQUEST_LIST:
            self.count = int(msg.count)
            self.n_expected = self.count
            self.total_deadline = now + self.config.total_for(self.count)
            self._arm_timer(now, progressed=True)
            if self.count == 0:
                return self._finish()
            self.step = Step.REQUEST_ITEMS
            return [self._request_missing()]
        if kind in ("MISSION_ITEM_INT", "MISSION_ITEM") and self.step == Step.REQUEST_ITEMS:
            seq = msg.seq
            if not 0 <= seq < (self.count or 0) or seq in self.received:
                return []  # a duplicate or a stray item: the request for the gap stands
            self.received[seq] = item_from_msg(msg)
            self._arm_timer(now, progressed=True)
            if len(self.received) == self.count:
                return self._finish()
            return [self._request_missing()]
        if kind == "MISSION_ACK" and self.step in (Step.REQUEST_LIST, Step.REQUEST_ITEMS):
            result = _result(msg.type)
            if result == MissionResult.ACCEPTED:
                return []  # a late ACK of an earlier transfer
            return self._fail(MissionRejected(
                f"{self.kind} refused at {self.where()}: {result.name}: {RESULT_TEXT[result]}", result,
                None), cancel=False)
        return []


class ClearMachine(TransferMachine):
    """Clear the vehicle's mission (MISSION_CLEAR_ALL until acknowledged)."""

    kind = "mission clear"

    def __init__(self, target: tuple[int, int], config: TransferConfig = TransferConfig(),
                 mission_type: int = MAV_MISSION_TYPE_MISSION) -> None:
        super().__init__(target, config, mission_type)

    @property
    def progress(self) -> tuple[int, int]:
        return (1 if self.step == Step.DONE else 0), 1

    def start(self, now: float) -> list:
        self.step = Step.WAIT_ACK
        self.total_deadline = now + self.config.total_for(0)
        self._arm_timer(now, progressed=True)
        return self._resend()

    def _resend(self) -> list:
        return [mavlink.MAVLink_mission_clear_all_message(self.target[0], self.target[1], self.mission_type)]

    def on_message(self, msg, now: float) -> list:
        if self.done or not self._mine(msg) or msg.get_type() != "MISSION_ACK":
            return []
        result = _result(msg.type)
        if result == MissionResult.ACCEPTED:
            self.step = Step.DONE
            return []
        return self._fail(MissionRejected(f"{self.kind} refused: {result.name}: {RESULT_TEXT[result]}", result,
                                          None), cancel=False)
