"""Reading one servo's status packet with dynamixel-sdk, refusing a late reply to an earlier request.

The sdk's `readRx` (and `readTxRx`) take the first status packet whose id matches. A reply that
came after its request had timed out (a servo, a USB adapter or a loaded host running late) is
then still on the line when the next request is sent, and that request takes it as its answer:
a present-position reply read as Hardware Error Status becomes a spurious hardware fault. A
Protocol 2.0 status packet says its parameter count (LENGTH = parameters + 4: instruction, error,
CRC), so a packet from the right servo with another count is an earlier request's reply: it is
dropped and the read goes on until the right one or the request's timeout.
"""

from __future__ import annotations

import logging

from dynamixel_sdk import PacketHandler, PortHandler
from dynamixel_sdk.protocol2_packet_handler import PKT_ERROR, PKT_ID, PKT_LENGTH_H, PKT_LENGTH_L, PKT_PARAMETER0
from dynamixel_sdk.robotis_def import COMM_SUCCESS

logger = logging.getLogger(__name__)

_STATUS_OVERHEAD = 4  # instruction, error, CRC (2) in a status packet's LENGTH


def read_status(ph: PacketHandler, port: PortHandler, servo_id: int, length: int) -> tuple[list[int], int, int]:
    """(the `length` parameter bytes, sdk result, error byte) of `servo_id`'s status packet that
    answers a read of `length` bytes; the request was sent (and its timeout set) by the caller."""
    while True:
        packet, result = ph.rxPacket(port, False)
        if result != COMM_SUCCESS:
            return [], result, 0
        count = packet[PKT_LENGTH_L] | (packet[PKT_LENGTH_H] << 8)
        if packet[PKT_ID] == servo_id and count == length + _STATUS_OVERHEAD:
            return list(packet[PKT_PARAMETER0 + 1:PKT_PARAMETER0 + 1 + length]), result, packet[PKT_ERROR]
        logger.debug("dropped a late status packet of servo %d (%d parameters) while reading %d bytes of servo %d",
                     packet[PKT_ID], count - _STATUS_OVERHEAD, length, servo_id)
