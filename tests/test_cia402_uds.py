"""The Unix-socket CAN interface: python-can finds it by name and frames reach every other node."""

import can
import pytest
from endolock.hil.can_uds import UdsHub, decode

pytestmark = pytest.mark.timeout(10)


def test_frames_reach_the_other_buses_but_not_the_sender(tmp_path):
    path = str(tmp_path / "bus.sock")
    with UdsHub(path) as hub:
        a = can.Bus(interface="uds", channel=path)
        b = can.Bus(interface="uds", channel=path)
        c = can.Bus(interface="uds", channel=path)
        try:
            a.send(can.Message(arbitration_id=0x181, data=b"\x27\x06\x01\x00\x00\x00", is_extended_id=False))
            for bus in (b, c):
                msg = bus.recv(timeout=2.0)
                assert (msg.arbitration_id, bytes(msg.data), msg.dlc) == (0x181, b"\x27\x06\x01\x00\x00\x00", 6)
            assert a.recv(timeout=0.05) is None
            b.shutdown()  # a node that leaves (or dies) does not stop the others
            a.send(can.Message(arbitration_id=0x80, data=b"", is_extended_id=False))
            assert c.recv(timeout=2.0).arbitration_id == 0x80
            assert hub.frames == 2
        finally:
            a.shutdown()
            c.shutdown()


def test_no_hub_is_an_initialisation_error_and_bad_frames_decode_to_none(tmp_path):
    with pytest.raises(can.CanInitializationError, match="no CAN hub"):
        can.Bus(interface="uds", channel=str(tmp_path / "none.sock"))
    assert decode(b"\x00" * 5, "x") is None
