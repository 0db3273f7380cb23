"""Hostile input to every sensor parser (issue 12): the datagrams and frames the probe found,
and a seeded fuzz run per parser with a per-input time limit.

The contract (``sensors/wire``): ``feed`` returns samples or drops with a counted reason; it
never raises, never loops, and never emits NaN or a non-unit quaternion. The fuzz run feeds
``FIP_FUZZ_N`` inputs per parser (default 10^5; ``FIP_FUZZ_N=1000000`` for the long run):
random bytes, mutated valid packets, and structure-aware attacks (OSC bundles with wrong,
negative and nested element sizes; serial frames and UDP packets with valid CRCs and
lengths that disagree with their counts). An input that takes longer than ``FIP_FUZZ_LIMIT_S``
(default 1 s) fails the test as a hang (SIGALRM interrupts a Python loop).
"""

from __future__ import annotations

import math
import os
import random
import signal
import struct
import time

import pytest

from fip_bridge.sensors.wire import fipudp, osc, serial_frame, serial_line, slimevr
from fip_bridge.sensors.wire.conventions import MAX_ACC

N = int(os.environ.get("FIP_FUZZ_N", "100000"))
LIMIT_S = float(os.environ.get("FIP_FUZZ_LIMIT_S", "1.0"))
HOSTILE_OSC = b"#bundle\0" + bytes(8) + struct.pack(">i", -4)   # the probe's 20 bytes


class Hang(Exception):
    pass


def _alarm(signum, frame):
    raise Hang()


class TimeLimit:
    """Each ``with`` block gets ``LIMIT_S`` seconds; past it, ``Hang`` is raised inside it."""

    def __enter__(self):
        signal.setitimer(signal.ITIMER_REAL, LIMIT_S)

    def __exit__(self, *exc):
        signal.setitimer(signal.ITIMER_REAL, 0)


@pytest.fixture(autouse=True)
def _sigalrm():
    old = signal.signal(signal.SIGALRM, _alarm)
    yield
    signal.setitimer(signal.ITIMER_REAL, 0)
    signal.signal(signal.SIGALRM, old)


def check(parser, data: bytes) -> list:
    """Feed one input under the time limit; every sample is finite, unit and bounded."""
    try:
        with TimeLimit():
            out = parser.feed(data, 1.0)
            parser.outgoing()
            if hasattr(parser, "commands"):
                parser.commands()
    except Hang:
        pytest.fail(f"{type(parser).__name__} hung (> {LIMIT_S} s) on {data[:64].hex()}")
    assert isinstance(out, list)
    for s in out:
        assert all(math.isfinite(v) for v in (*s.quat, *s.acc, s.t))
        assert abs(math.fsum(v * v for v in s.quat) - 1.0) < 1e-9
        assert math.fsum(v * v for v in s.acc) <= MAX_ACC ** 2 * (1 + 1e-9)
    return out


# -- the probe's findings ------------------------------------------------------------------

def test_osc_negative_bundle_element_size_is_dropped_not_a_hang():
    """Finding 1: python-osc loops forever on this datagram; ours drops it, counted."""
    p = osc.OscParser()
    assert check(p, HOSTILE_OSC) == []
    assert p.stats["malformed"] == 1 and p.stats["bad_element_size"] == 1
    for size in (0, -1, 3, 1 << 30, -(1 << 31)):
        assert check(p, b"#bundle\0" + bytes(8) + struct.pack(">i", size) + bytes(8)) == []
    assert p.stats["bad_element_size"] == 6
    # still a working parser afterwards
    good = osc.encode_bundle("p", [("head", (1, 0, 0, 0), (0, 0, 1))], t=2.0)
    assert [s.device for s in check(p, good)] == ["p/head"]


def test_osc_bundle_depth_and_element_caps():
    msg = osc.encode_bundle("p", [("head", (1, 0, 0, 0), (0, 0, 1))])[20:]  # one message

    def nest(content: bytes, depth: int) -> bytes:
        for _ in range(depth):
            content = b"#bundle\0" + bytes(8) + struct.pack(">i", len(content)) + content
        return content
    p = osc.OscParser()
    assert len(check(p, nest(msg, osc.MAX_DEPTH))) == 1
    assert check(p, nest(msg, osc.MAX_DEPTH + 1)) == [] and p.stats["bundle_too_deep"] == 1
    many = b"#bundle\0" + bytes(8) + (struct.pack(">i", 4) + b"/x\0\0") * (osc.MAX_ELEMENTS + 1)
    assert check(p, many) == [] and p.stats["too_many_messages"] == 1
    assert p.stats["malformed"] == 2


def test_osc_decoder_agrees_with_python_osc_on_valid_packets():
    """The same messages as python-osc reads (on packets it does not choke on)."""
    from pythonosc.osc_bundle_builder import IMMEDIATELY, OscBundleBuilder
    from pythonosc.osc_message_builder import OscMessageBuilder
    inner = OscBundleBuilder(IMMEDIATELY)
    m = OscMessageBuilder("/a/b")
    for a in (1, 2.5, "txt", b"\x01\x02\x03", True, False, None, 1 << 40):
        m.add_arg(a)
    inner.add_content(m.build())
    outer = OscBundleBuilder(IMMEDIATELY)
    outer.add_content(inner.build())
    m2 = OscMessageBuilder("/c")
    m2.add_arg(0.25, "d")
    outer.add_content(m2.build())
    assert osc.decode(outer.build().dgram) == [
        ("/a/b", [1, 2.5, "txt", b"\x01\x02\x03", True, False, None, 1 << 40]), ("/c", [0.25])]


def test_frame_with_a_count_that_does_not_fit_its_length_is_dropped():
    """Finding 4: a CRC-valid frame whose sensor count disagrees with its length byte raised
    ``struct.error`` out of ``feed`` (and lost the chunk's other samples)."""
    good = serial_frame.encode_frame([(0, (1, 0, 0, 0), (0, 0, 0))], 5)
    body = bytearray(good[2:-2])
    body[2] = 6                      # six sensors claimed, one sensor's length
    bad = serial_frame.SYNC + bytes(body) + serial_frame.crc16(bytes(body)).to_bytes(2, "little")
    p = serial_frame.FrameParser()
    out = check(p, good + bad + good)
    assert len(out) == 2 and p.stats["bad_count"] == 1 and p.stats["malformed"] == 1


# -- the fuzz run --------------------------------------------------------------------------

def _mutate(rng: random.Random, pkt: bytes) -> bytes:
    b = bytearray(pkt)
    for _ in range(rng.randint(1, 4)):
        op = rng.randrange(6)
        i = rng.randrange(len(b) + 1)
        if op == 0 and b:
            b[min(i, len(b) - 1)] ^= 1 << rng.randrange(8)
        elif op == 1 and b:
            b[min(i, len(b) - 1)] = rng.randrange(256)
        elif op == 2:
            del b[i:]
        elif op == 3:
            b[i:i] = rng.randbytes(rng.randint(1, 8))
        elif op == 4:               # sizes and counts live in 32-bit words
            b[i:i + 4] = struct.pack(">i", rng.choice((-4, -1, 0, 1, 3, 4, 1 << 30, -(1 << 31))))
        else:                       # NaN, inf, huge floats
            b[i:i + 4] = rng.choice((b"\x7f\xc0\0\0", b"\x7f\x80\0\0", b"\0\0\xc0\x7f", b"\x4f\xff\xff\xff"))
    return bytes(b)


_OSC_MESSAGES = [osc.encode_bundle("p", [(site, (1, 0, 0, 0), (0, 0, 1))])[20:]
                 for site in ("head", "pelvis", "9", "calibrate", "yaw_reset", "x")]


def _osc_attack(rng: random.Random) -> bytes:
    """A bundle tree with random depth, element counts and (often wrong) element sizes."""
    def element(depth: int) -> bytes:
        if depth == 0 or rng.random() < 0.4:
            return rng.choice(_OSC_MESSAGES)
        parts = []
        for _ in range(rng.randint(0, 4)):
            c = element(depth - 1)
            size = len(c) if rng.random() < 0.7 else rng.choice(
                (-4, -1, 0, 2, len(c) + 4, len(c) - 4, 1 << 31 - 1, -(1 << 31)))
            parts.append(struct.pack(">i", size) + c)
        return b"#bundle\0" + bytes(8) + b"".join(parts)
    return element(rng.randint(1, osc.MAX_DEPTH + 3))[:osc.MAX_DATAGRAM]


def _frame_attack(rng: random.Random) -> bytes:
    """CRC-valid frames whose version, count and length bytes are random."""
    n = rng.randint(0, 8)
    body = bytes((rng.choice((1, 1, 1, 2)), rng.randrange(256) if rng.random() < 0.3 else 5 + 15 * n,
                  rng.randint(0, 8))) + rng.randbytes(4 + 15 * n)
    return serial_frame.SYNC + body + serial_frame.crc16(body).to_bytes(2, "little")


def _udp_attack(rng: random.Random) -> bytes:
    n = rng.randint(0, 8)
    head = struct.pack("<4sBBHII", b"FIPU", 1, rng.randint(0, 8), 0, rng.randrange(1 << 32), 3)
    return head + rng.randbytes(max(0, 37 * n + rng.choice((0, 0, 0, 1, -1))))


def _seeds():
    six = [(k, (1, 0.1 * k, 0, 0), (0.5, 0, k)) for k in range(6)]
    inner = struct.pack(">BB7h", 23, 1, 0, 0, 0, 32767, 128, 0, 0)
    rot = bytes.fromhex("00 00 00 11 00 00 00 00 00 00 00 02 00 01 00 00 00 00 00 00 00 00 3f 35 "
                        "04 f3 3f 35 04 f3 00")
    return {
        serial_line.LineParser: ([b"head,1,0,0,0,0,0,0,5\nleft_shank,0.5,0.5,0.5,0.5,1,2,3\n",
                                  b"pelvis,nan,0,0,0,1e309,0,0\n" + b"9" * 300], None),
        serial_frame.FrameParser: ([serial_frame.encode_frame(six, 7),
                                    serial_frame.encode_frame(six[:1], 1 << 31)], _frame_attack),
        fipudp.FipUdpParser: ([fipudp.encode_packet(3, 1, [(*s, 10) for s in six])], _udp_attack),
        slimevr.SlimeVRParser: ([rot, struct.pack(">iq", 101, 5) + (bytes((len(inner),)) + inner) * 3,
                                 bytes.fromhex("00 00 00 04 00 00 00 00 00 00 00 03 3f 80 00 00 40 00 "
                                               "00 00 40 40 00 00 00")], None),
        osc.OscParser: ([osc.encode_bundle("p", [("head", (1, 0, 0, 0), (0, 0, 1))] * 3, t=1.0),
                         HOSTILE_OSC], _osc_attack),
    }


HANDSHAKE = bytes.fromhex("00 00 00 03 00 00 00 00 00 00 00 01 00 00 00 00 00 00 00 00 00 00 00 00 "
                          "00 00 00 00 00 00 00 00 00 00 00 00 00 00 00 13 05 30 2e 35 2e 30 02 00 "
                          "00 00 00 01")


@pytest.mark.slow
@pytest.mark.parametrize("parser_cls", list(_seeds()), ids=lambda c: c.name)
def test_fuzz(parser_cls):
    """``N`` inputs through one parser instance (streams keep state across them): random
    bytes, mutated seeds and attacks; none raises, hangs or emits a bad sample."""
    seeds, attack = _seeds()[parser_cls]
    rng = random.Random(f"fip-fuzz-{parser_cls.name}")
    p = parser_cls()
    if parser_cls is slimevr.SlimeVRParser:
        check(p, HANDSHAKE)
    t0 = time.perf_counter()
    for k in range(N):
        r = k % 4
        if r == 0:
            data = rng.randbytes(rng.choice((1, 4, 16, 40, 200, 1500)))
        elif r == 1 and attack is not None:
            data = attack(rng)
        elif r == 2 and attack is not None:
            data = _mutate(rng, attack(rng))
        else:
            data = _mutate(rng, rng.choice(seeds))
        check(p, data)
        if parser_cls is slimevr.SlimeVRParser and k % 1000 == 0:
            check(p, HANDSHAKE)
    elapsed = time.perf_counter() - t0
    assert p.stats["packets"] > 0 and p.stats["malformed"] + p.stats.get("skipped_bytes", 0) > 0
    print(f"{parser_cls.name}: {N} inputs in {elapsed:.1f} s, stats {dict(sorted(p.stats.items()))}")
    # still working: a stream resynchronises, a datagram parser takes a fresh good packet
    if parser_cls is serial_frame.FrameParser:
        assert len(check(p, seeds[0] * 2)) >= 6
    elif parser_cls is osc.OscParser:
        assert len(check(p, seeds[0])) == 3
