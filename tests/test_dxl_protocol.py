"""Protocol 2.0 codec: CRC, byte stuffing, and a parser that survives any byte stream."""

import random
import struct

import pytest
from endolock.drivers import dxl_protocol as dxl

pytestmark = pytest.mark.timeout(10)


def test_crc_matches_the_published_ping_packet():
    # ROBOTIS e-manual, Protocol 2.0, PING example for ID 1: ... 19 4E
    assert dxl.ping(1) == bytes.fromhex("ff ff fd 00 01 03 00 01 19 4e")


def test_status_packet_layout_and_length_field():
    pkt = dxl.status(1, 0, bytes([0x06, 0x04, 0x26]))  # PING reply of an XM430 (model 1030)
    assert pkt[:8] == bytes.fromhex("ff ff fd 00 01 07 00 55")
    assert struct.unpack_from("<H", pkt, 5)[0] == len(pkt) - 7


def test_stuffing_keeps_headers_out_of_the_body_and_round_trips():
    params = b"\x74\x00" + b"\xff\xff\xfd\x00" + b"\xff\xff\xfd"
    pkt = dxl.encode(3, dxl.WRITE, params)
    assert pkt[4:].count(b"\xff\xff\xfd\x00") == 0  # no second header inside
    assert b"\xff\xff\xfd\xfd" in pkt
    [got] = dxl.Parser().feed(pkt)
    assert (got.dxl_id, got.instruction, got.params) == (3, dxl.WRITE, params)


def test_parser_skips_garbage_and_recovers_after_corrupt_and_truncated_packets():
    good1 = dxl.status(1, 0, b"\x01\x02\x03\x04")
    good2 = dxl.status(2, 0, b"\x05\x06\x07\x08")
    corrupt = bytearray(dxl.status(3, 0, b"\x09\x09\x09\x09"))
    corrupt[-3] ^= 0xFF
    truncated = dxl.status(4, 0, b"\x0a\x0b\x0c\x0d")[:-4]
    stream = b"\x00\x13garbage" + good1 + bytes(corrupt) + truncated + good2 + b"\xff\xff"
    p = dxl.Parser()
    got = p.feed(stream)
    assert [(g.dxl_id, g.data) for g in got] == [(1, b"\x01\x02\x03\x04"), (2, b"\x05\x06\x07\x08")]
    assert p.stats.crc_errors >= 1
    assert p.stats.garbage_bytes >= 9
    assert p.pending == 2  # a possible header start is kept, not counted as garbage


def test_parser_byte_by_byte_equals_all_at_once():
    pkts = [dxl.sync_read([1, 2, 3, 4], 128, 8), dxl.sync_write(116, 4, {1: b"\xff\xff\xfd\x00", 2: b"\x00" * 4})]
    stream = b"".join(pkts)
    p = dxl.Parser()
    out = []
    for b in stream:
        out += p.feed(bytes([b]))
    assert [x.params for x in out] == [x.params for x in dxl.Parser().feed(stream)]
    assert len(out) == 2 and out[1].params[4:9] == b"\x01\xff\xff\xfd\x00"


def test_parser_counts_impossible_lengths_and_never_raises_on_random_bytes():
    p = dxl.Parser(max_length=64)
    p.feed(dxl.HEADER + b"\x01\xff\x7f" + b"\x00" * 10)
    assert p.stats.bad_length == 1
    rng = random.Random(1)
    noise = bytes(rng.randrange(256) for _ in range(20000))
    q = dxl.Parser()
    q.feed(noise + dxl.ping(7))
    assert q.stats.garbage_bytes > 19000
    assert any(pk.dxl_id == 7 for pk in q.feed(dxl.ping(7)))  # still parsing afterwards


def test_sync_write_refuses_wrong_sizes():
    with pytest.raises(ValueError, match="expected 4"):
        dxl.sync_write(116, 4, {1: b"\x00\x00"})
