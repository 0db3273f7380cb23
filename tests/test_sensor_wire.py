"""Sensor wire parsers: exact values from hand-built bytes (the examples in protocol/inputs.md),
the fast conversion path against body.frames/rotations, malformed input, and fuzzing."""

import math
import struct

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from fip_bridge.body import frames, rotations
from fip_bridge.sensors.wire import fipudp, osc, serial_frame, serial_line, slimevr
from fip_bridge.sensors.wire.conventions import (MAX_ACC, STANDARD_GRAVITY, WORLD_FRAMES,
                                                 Conventions, Converter, world_basis)

C = math.sqrt(0.5)
HEX = {  # the examples in protocol/inputs.md
    "frame": "a5 5a 01 23 02 d2 04 00 00 05 00 40 00 00 00 00 00 00 00 00 00 00 80 00 00 41 2d "
             "41 2d 00 00 00 00 80 00 00 00 00 00 2e d3",
    "udp": "46 49 50 55 01 01 00 00 07 00 00 00 2a 00 00 00 04 f3 04 35 3f 00 00 00 00 00 00 00 "
           "00 f3 04 35 3f 00 00 80 3f 00 00 00 00 00 00 00 00 60 e3 16 00 00 00 00 00",
    "handshake": "00 00 00 03 00 00 00 00 00 00 00 01 00 00 00 00 00 00 00 00 00 00 00 00 00 00 "
                 "00 00 00 00 00 00 00 00 00 00 00 00 00 13 05 30 2e 35 2e 30 02 00 00 00 00 01",
    "rotation": "00 00 00 11 00 00 00 00 00 00 00 02 00 01 00 00 00 00 00 00 00 00 3f 35 04 f3 "
                "3f 35 04 f3 00",
    "acceleration": "00 00 00 04 00 00 00 00 00 00 00 03 3f 80 00 00 40 00 00 00 40 40 00 00 00",
    "osc": "2f 66 69 70 2f 61 6c 69 63 65 2f 68 65 61 64 00 2c 66 66 66 66 66 66 66 00 00 00 00 "
           "3f 35 04 f3 00 00 00 00 00 00 00 00 3f 35 04 f3 3f 80 00 00 00 00 00 00 00 00 00 00",
}
PARSERS = [serial_line.LineParser, serial_frame.FrameParser, fipudp.FipUdpParser,
           slimevr.SlimeVRParser, osc.OscParser]


def approx(v, tol=1e-6):
    return pytest.approx(v, abs=tol)


def check_sample(s):
    assert all(math.isfinite(v) for v in (*s.quat, *s.acc, s.t))
    assert math.sqrt(sum(v * v for v in s.quat)) == approx(1.0, 1e-9)
    assert math.sqrt(sum(v * v for v in s.acc)) <= MAX_ACC * (1 + 1e-9)


# -- the fast path is the torch formula -----------------------------------------------------

@pytest.mark.parametrize("world", sorted(WORLD_FRAMES))
@pytest.mark.parametrize("acc_frame", ["sensor", "world"])
@pytest.mark.parametrize("gravity", [False, True])
def test_converter_matches_body_frames(world, acc_frame, gravity):
    g = torch.Generator().manual_seed(0)
    q = rotations.quat_normalize(torch.randn(64, 4, generator=g, dtype=torch.float64))
    a = torch.randn(64, 3, generator=g, dtype=torch.float64) * 5
    b = world_basis(world).double()
    ref_r = frames.change_basis_rotations(b, rotations.quat_to_matrix(q))
    a_world = rotations.quat_rotate(q, a) if acc_frame == "sensor" else a
    ref_a = frames.change_basis_points(b, a_world)
    if gravity:
        ref_a = ref_a - torch.tensor([0.0, STANDARD_GRAVITY, 0.0], dtype=torch.float64)
    conv = Converter(Conventions("xyzw", world, acc_frame, "m/s^2", gravity))
    for i in range(64):
        quat, acc = conv.convert(*rotations.wxyz_to_xyzw(q[i] * 3.0).tolist(), *a[i].tolist())
        assert torch.allclose(rotations.quat_to_matrix(torch.tensor(quat, dtype=torch.float64)),
                              ref_r[i], atol=1e-12)
        assert quat[0] >= 0.0
        assert acc == approx(ref_a[i].tolist(), 1e-12)


def test_converter_units_and_limits():
    conv = Converter(Conventions(acc_units="g", world="yup", acc_frame="world",
                                 gravity_included=True))
    quat, acc = conv.convert(2.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0)  # at rest: reads 1 g up
    assert quat == (1.0, 0.0, 0.0, 0.0) and acc == approx((0.0, 0.0, 0.0))
    for bad in ((0, 0, 0, 0), (math.nan, 0, 0, 1), (math.inf, 0, 0, 0), (1e-7, 0, 0, 0)):
        assert conv.convert(*bad, 0, 0, 0) is None and conv.reason == "bad_quat"
    for acc in ((51.0, 0, 0), (math.nan, 0, 0), (0, 0, -math.inf)):
        assert conv.convert(1, 0, 0, 0, *acc) is None and conv.reason == "bad_acc"
    with pytest.raises(ValueError):
        Conventions(world="ned")


# -- exact values ----------------------------------------------------------------------------

def test_line_zup_to_yup_exact():
    p = serial_line.LineParser()
    # 90 deg yaw about the sensor world's Z (up) is 90 deg about the model's Y (up); the sensor's
    # X axis, turned to world +Y (north), lands on the model's -Z.
    out = p.feed(b"# BNO08x ready\nhead,0.7071068,0,0,0.7071068,1,0,0,1500\r\n", 9.0)
    (s,) = out
    assert (s.input, s.device, s.t) == ("serial", "head", 1.5)
    assert s.quat == approx((C, 0.0, C, 0.0)) and s.acc == approx((0.0, 0.0, -1.0))
    # 90 deg about Z-up's X stays about X; 90 deg about Z-up's Y becomes about the model's -Z.
    (a,) = p.feed(b"3,0.7071068,0.7071068,0,0,0,0,2\n", 9.5)
    (b,) = p.feed(b"pelvis,0.7071068,0,0.7071068,0,0,0,0\n", 9.75)
    assert a.device == "right_shank" and a.t == 9.5
    assert a.quat == approx((C, C, 0.0, 0.0)) and a.acc == approx((0.0, 0.0, 2.0))
    assert b.quat == approx((C, 0.0, 0.0, -C))
    assert p.stats == {"packets": 3, "samples": 3, "malformed": 0, "comments": 1}


def test_line_partial_chunks_and_malformed():
    p = serial_line.LineParser(input_name="serial:/dev/ttyUSB0")
    line = b"17,1,0,0,0,0.5,0,0,20\n"
    assert [p.feed(line[i:i + 1], 0.0) for i in range(len(line) - 1)] == [[]] * (len(line) - 1)
    (s,) = p.feed(line[-1:], 0.0)
    assert (s.input, s.device, s.quat, s.t) == ("serial:/dev/ttyUSB0", "17", (1.0, 0, 0, 0), 0.02)
    bad = [b"head,1,0,0,0,0,0\n", b"knee,1,0,0,0,0,0,0\n", b"head,1,0,0,x,0,0,0\n",
           b"head,0,0,0,0,0,0,0\n", b"head,nan,0,0,1,0,0,0\n", b"head,1,0,0,0,600,0,0\n",
           b"head,1,0,0,0,0,0,0,-5\n", b"head,1,0,0,0,0,0,0,inf\n", b"\xff\xfe,1\n", b"999,1,0,0,0,0,0,0\n"]
    assert p.feed(b"".join(bad), 0.0) == []
    assert p.stats["malformed"] == len(bad)
    assert p.stats["bad_quat"] == 2 and p.stats["bad_acc"] == 1 and p.stats["bad_site"] == 2
    assert p.feed(b"x" * 1000, 0.0) == [] and p.stats["line_too_long"] == 1
    assert p.feed(b"yyy\nhead,1,0,0,0,0,0,0\n", 1.0)[0].device == "head"  # rest of it skipped


def test_frame_exact_and_resync():
    data = bytes.fromhex(HEX["frame"])
    assert data == serial_frame.encode_frame([(5, (1, 0, 0, 0), (0, 0, 1)),
                                              (0, (C, C, 0, 0), (1, 0, 0))], 1234)
    assert serial_frame.crc16(b"123456789") == 0x29B1  # the CRC-16/CCITT-FALSE check value
    p = serial_frame.FrameParser()
    out = p.feed(b"boot: ok\r\n\xa5" + data[:10], 3.0) + p.feed(data[10:] + data, 3.0)
    assert [s.device for s in out] == ["pelvis", "left_forearm"] * 2
    assert out[0].quat == (1.0, 0.0, 0.0, 0.0) and out[0].acc == approx((0.0, 1.0, 0.0))
    assert out[1].quat == approx((C, C, 0.0, 0.0), 1e-4) and out[1].acc == approx((1.0, 0, 0))
    assert out[0].t == 1.234
    corrupt = bytearray(data)
    corrupt[20] ^= 0x01
    assert p.feed(bytes(corrupt) + data, 0.0)[0].device == "pelvis"
    assert p.stats["bad_crc"] == 1 and p.stats["packets"] == 3


def test_fipudp_exact_and_order():
    data = bytes.fromhex(HEX["udp"])
    assert data == fipudp.encode_packet(7, 42, [(4, (C, 0, 0, C), (1, 0, 0), 1_500_000)])
    p = fipudp.FipUdpParser()
    (s,) = p.feed(data, 0.0)
    assert (s.device, s.t) == ("42:head", 1.5)
    assert s.quat == approx((C, 0.0, C, 0.0)) and s.acc == approx((0.0, 0.0, -1.0))
    pk = lambda seq, dev=42: fipudp.encode_packet(seq, dev, [(9, (1, 0, 0, 0), (0, 0, 0), 0)])
    assert p.feed(data, 0.0) == [] and p.feed(pk(6), 0.0) == []       # duplicate, late
    assert len(p.feed(pk(8), 0.0)) == 1 and len(p.feed(pk(3, dev=5), 0.0)) == 1  # other device
    assert p.feed(pk(0), 0.0) == []  # 8 behind: late, not a restart
    assert p.stats["out_of_order"] == 3
    assert len(p.feed(pk(100_000), 0.0)) == 1 and len(p.feed(pk(2), 0.0)) == 1  # a restart
    q = fipudp.FipUdpParser()
    assert len(q.feed(pk(0xFFFFFFFF), 0.0)) == 1 and len(q.feed(pk(0), 0.0)) == 1  # wraps
    for bad, reason in ((data[:-1], "bad_length"), (data + b"\0", "bad_length"),
                        (b"XIPU" + data[4:], "bad_magic"), (data[:4] + b"\x02" + data[5:], "bad_version"),
                        (data[:8], "too_short")):
        assert q.feed(bad, 0.0) == [] and q.stats[reason] >= 1


def test_slimevr_exact_handshake_and_pairing():
    p = slimevr.SlimeVRParser(fallback_id="127.0.0.1:5555")
    rot, acc = bytes.fromhex(HEX["rotation"]), bytes.fromhex(HEX["acceleration"])
    assert p.feed(rot, 1.0) == [] and p.stats["no_handshake"] == 1 and p.outgoing() == []
    assert p.feed(bytes.fromhex(HEX["handshake"]), 1.0) == []
    assert p.outgoing() == [b"\x03Hey OVR =D 5" + bytes(51)]
    assert (p.mac, p.firmware, p.protocol) == ("02:00:00:00:00:01", "0.5.0", 19)
    (s,) = p.feed(rot, 1.1)  # no acceleration seen yet: emitted at once
    assert s.device == "02:00:00:00:00:01:0" and s.t == 1.1
    assert s.quat == approx((C, 0.0, C, 0.0)) and s.acc == (0.0, 0.0, 0.0)
    assert p.feed(acc, 1.2) == []
    assert p.feed(rot, 1.3) == [] and p.stats["out_of_order"] == 1  # number 2 again
    n = 10
    r2 = slimevr.encode_rotation(n, 0, (0, 0, 0, 1))
    assert p.feed(r2, 1.4) == []  # now waits for its acceleration
    (s,) = p.feed(slimevr.encode_acceleration(n + 1, 0, (1, 2, 3)), 1.5)
    # protocol 19 < 22: (1, 2, 3) turned -90 deg about Z is (2, -1, 3); Z-up -> Y-up (2, 3, 1)
    assert s.quat == (1.0, 0.0, 0.0, 0.0) and s.acc == approx((2.0, 3.0, 1.0)) and s.t == 1.5
    assert p.outgoing() == [slimevr.HEARTBEAT]  # 0.5 s after the handshake
    # Type 23 (int16) inside a v2 bundle; a sensor-info packet gets its acknowledgement.
    inner = struct.pack(">BB7h", 23, 1, 0, 0, 0, 32767, 128, 0, 0)
    info = struct.pack(">BBBB", 15, 1, 1, 0)
    bundle = struct.pack(">iq", 101, n + 2) + bytes((len(inner),)) + inner + bytes((len(info) ,)) + info
    (s,) = p.feed(bundle, 1.6)
    assert s.device == "02:00:00:00:00:01:1" and s.quat == approx((1, 0, 0, 0)) and s.acc == approx((0, 0, 1))
    assert p.outgoing() == [struct.pack(">iBB", 15, 1, 1)]
    assert p.feed(struct.pack(">iqB", 22, n + 3, 4), 1.65) == []  # firmware feature flags
    assert p.outgoing() == [b"\0\0\0\x16" + bytes(8) + b"\x03"]
    n += 1
    # Bundle v1 (u16 lengths, i32 types) with a rotation and its acceleration.
    r, a = slimevr.encode_rotation(0, 0, (0, 0, 0, 1))[12:], slimevr.encode_acceleration(0, 0, (0, 0, 1))[12:]
    b1 = struct.pack(">iq", 100, n + 3) + b"".join(
        struct.pack(">Hi", len(x) + 4, t) + x for t, x in ((17, r), (4, a)))
    (s,) = p.feed(b1, 1.7)
    assert s.acc == approx((0.0, 1.0, 0.0))
    # A new handshake (tracker rebooted) resets the packet numbers.
    p.feed(bytes.fromhex(HEX["handshake"]), 2.0)
    assert len(p.feed(slimevr.encode_rotation(1, 2, (0, 0, 0, 1)), 2.1)) == 1
    p.outgoing()
    p.poll(2.3)
    assert p.outgoing() == []
    p.poll(2.6)  # timers come from outside: the transport polls
    assert p.outgoing() == [slimevr.HEARTBEAT]
    p.poll(40.0)  # silent for 30 s: gone, no more heartbeats
    assert p.outgoing() == []
    assert p.stats["malformed"] == 0


def test_osc_exact_bundle_and_ignored():
    p = osc.OscParser()
    (s,) = p.feed(bytes.fromhex(HEX["osc"]), 4.0)
    assert (s.device, s.t) == ("alice/head", 4.0)
    assert s.quat == approx((C, 0.0, C, 0.0)) and s.acc == approx((0.0, 0.0, -1.0))
    data = osc.encode_bundle("bob", [("pelvis", (1, 0, 0, 0), (0, 0, 1)),
                                     ("12", (0, 0, 0, 1), (0, 0, 0))], t=7.25)
    out = p.feed(data, 0.0)
    assert [(x.device, x.t) for x in out] == [("bob/pelvis", 7.25), ("bob/12", 7.25)]
    assert out[0].acc == approx((0.0, 1.0, 0.0)) and out[1].quat == approx((0.0, 0.0, 1.0, 0.0))
    from pythonosc.osc_message_builder import OscMessageBuilder

    def msg(addr, *args):
        m = OscMessageBuilder(addr)
        for a in args:
            m.add_arg(a)
        return m.build().dgram
    assert p.feed(msg("/VMC/Ext/OK", 1), 0.0) == [] and p.stats["ignored_addresses"] == 1
    for bad in (msg("/fip/alice/knee", *[1.0] * 7), msg("/fip/a/head", 1.0, 0.0),
                msg("/fip/a/head", "1", *[0.0] * 6), msg("/fip/a/b/c", *[1.0] * 7), b"/fip\0\0\0\0,f\0"):
        assert p.feed(bad, 0.0) == []
    assert p.stats["malformed"] == 5


def _osc(addr, *args):
    from pythonosc.osc_message_builder import OscMessageBuilder
    m = OscMessageBuilder(addr)
    for a in args:
        m.add_arg(a)
    return m.build()


def test_osc_commands_recorded_and_bad_ones_dropped():
    from pythonosc.osc_bundle_builder import IMMEDIATELY, OscBundleBuilder
    p = osc.OscParser()
    assert p.feed(_osc("/fip/alice/calibrate").dgram, 1.0) == []
    assert p.feed(_osc("/fip/0/calibrate", "npose", 5.0, 2).dgram, 1.0) == []
    assert p.feed(_osc("/fip/bob-2/calibrate", 0.0).dgram, 1.0) == []   # no pose: a countdown
    assert p.feed(_osc("/fip/x/yaw_reset").dgram, 1.0) == []
    # in a bundle next to samples: both come out (samples returned, the command recorded)
    b = OscBundleBuilder(IMMEDIATELY)
    b.add_content(_osc("/fip/0/head", *[1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]))
    b.add_content(_osc("/fip/0/yaw_reset"))
    (s,) = p.feed(b.build().dgram, 2.0)
    assert s.device == "0/head"
    C = osc.OscCommand
    assert p.commands() == [C("alice", "calibrate", "tpose", None, None),
                            C("0", "calibrate", "npose", 5.0, 2.0),
                            C("bob-2", "calibrate", "tpose", 0.0, None),
                            C("x", "yaw_reset"), C("0", "yaw_reset")]
    assert p.commands() == [] and p.stats["commands"] == 5 and p.stats["malformed"] == 0
    for bad in (_osc("/fip/a/calibrate", "tpose", 1.0, 2.0, 3.0), _osc("/fip/a/calibrate", 1.0, "npose"),
                _osc("/fip/a/calibrate", -1.0), _osc("/fip/a/calibrate", float("nan")),
                _osc("/fip/a/calibrate", float("inf")), _osc("/fip/a/calibrate", True),
                _osc("/fip/a/yaw_reset", 1.0), _osc("/fip/a/b/calibrate")):
        assert p.feed(bad.dgram, 0.0) == []
    assert p.commands() == [] and p.stats["malformed"] == 8 and p.stats["bad_command"] == 7
    # a pose name the server will refuse still comes out (it checks names and ranges)
    p.feed(_osc("/fip/a/calibrate", "apose", 99.0).dgram, 0.0)
    assert p.commands() == [C("a", "calibrate", "apose", 99.0, None)]
    for _ in range(osc.MAX_COMMANDS + 3):  # never drained: bounded, the oldest dropped
        p.feed(_osc("/fip/a/yaw_reset").dgram, 0.0)
    assert len(p.commands()) == osc.MAX_COMMANDS and p.stats["commands_dropped"] == 3


# -- fuzzing ---------------------------------------------------------------------------------

def _valid_inputs():
    """Seeds for mutation, per parser: the first is also a stream for the chunking test."""
    six = [(k, (1, 0.1 * k, 0, 0), (0.5, 0, k)) for k in range(6)]
    inner = struct.pack(">BB7h", 23, 1, 0, 0, 0, 32767, 128, 0, 0)
    return {
        serial_line.LineParser: [b"head,1,0,0,0,0,0,0,5\nleft_shank,0.5,0.5,0.5,0.5,1,2,3\n"],
        serial_frame.FrameParser: [bytes.fromhex(HEX["frame"]), serial_frame.encode_frame(six, 7)],
        fipudp.FipUdpParser: [fipudp.encode_packet(3, 1, [(*s, 10) for s in six])],
        slimevr.SlimeVRParser: [
            bytes.fromhex(HEX["rotation"]), bytes.fromhex(HEX["acceleration"]),
            struct.pack(">iq", 101, 5) + (bytes((len(inner),)) + inner) * 3,
            struct.pack(">iq", 100, 6) + struct.pack(">Hi", 23, 17) + bytes.fromhex(HEX["rotation"])[12:]],
        osc.OscParser: [osc.encode_bundle("p", [("head", (1, 0, 0, 0), (0, 0, 1))] * 3, t=1.0),
                        _osc("/fip/p/calibrate", "npose", 2.0, 3.0).dgram],
    }


def _feed_all(parser_cls, chunks):
    p = parser_cls()
    if parser_cls is slimevr.SlimeVRParser:
        p.feed(bytes.fromhex(HEX["handshake"]), 0.0)
    out = []
    for c in chunks:
        out += p.feed(c, 0.0)
        p.outgoing()
        for cmd in p.commands() if hasattr(p, "commands") else ():
            assert all(math.isfinite(x) and x >= 0 for x in (cmd.countdown_s, cmd.hold_s) if x is not None)
    for s in out:
        check_sample(s)
    assert p.stats["samples"] == len(out)
    return out


@pytest.mark.parametrize("parser_cls", PARSERS)
@settings(max_examples=100, deadline=None)
@given(chunks=st.lists(st.binary(max_size=300), max_size=6))
def test_fuzz_random_bytes(parser_cls, chunks):
    _feed_all(parser_cls, chunks)


@pytest.mark.parametrize("parser_cls", PARSERS)
@settings(max_examples=100, deadline=None)
@given(data=st.data())
def test_fuzz_mutated_packets(parser_cls, data):
    pkt = bytearray(data.draw(st.sampled_from(_valid_inputs()[parser_cls])))
    for _ in range(data.draw(st.integers(1, 4))):
        op = data.draw(st.sampled_from(["flip", "set", "cut", "grow", "float"]))
        i = data.draw(st.integers(0, max(0, len(pkt) - 1)))
        if op == "flip" and pkt:
            pkt[i] ^= 1 << data.draw(st.integers(0, 7))
        elif op == "set" and pkt:
            pkt[i] = data.draw(st.integers(0, 255))
        elif op == "cut":
            del pkt[i:]
        elif op == "grow":
            pkt[i:i] = data.draw(st.binary(min_size=1, max_size=8))
        elif op == "float" and len(pkt) >= i + 4:  # NaN, inf, huge values where floats live
            pkt[i:i + 4] = data.draw(st.sampled_from(
                [b"\x7f\xc0\0\0", b"\x7f\x80\0\0", b"\0\0\xc0\x7f", b"\x4f\xff\xff\xff"]))
    _feed_all(parser_cls, [bytes(pkt)])


@pytest.mark.parametrize("parser_cls", [serial_line.LineParser, serial_frame.FrameParser])
@settings(max_examples=50, deadline=None)
@given(cuts=st.lists(st.integers(0, 200), max_size=8), noise=st.binary(max_size=20))
def test_stream_chunking_does_not_matter(parser_cls, cuts, noise):
    stream = noise + b"\n" + _valid_inputs()[parser_cls][0] * 3
    cuts = sorted({min(c, len(stream)) for c in cuts})
    chunks = [stream[a:b] for a, b in zip([0] + cuts, cuts + [len(stream)])]
    assert _feed_all(parser_cls, chunks) == _feed_all(parser_cls, [stream])
