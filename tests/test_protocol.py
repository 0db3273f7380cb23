"""The WebSocket codec: exact values, the committed test vectors, strict decoding, fuzzing."""

import json
import math
from pathlib import Path

import msgpack
import numpy as np
import pytest
import torch
from hypothesis import given, settings, strategies as st

from fip_bridge.body import frames, rotations
from fip_bridge.body.joints import HUMANOID_BONES, JOINT_NAMES, PARENTS, SENSOR_SITES
from fip_bridge.outputs import pose as fl
from fip_bridge.outputs import protocol as P
from fip_bridge.outputs import vectors as V

VECTORS = Path(__file__).resolve().parents[1] / "protocol" / "vectors"
INDEX = json.loads((VECTORS / "index.json").read_text())
VALID = [e for e in INDEX if not e.get("invalid")]
INVALID = [e for e in INDEX if e.get("invalid")]


def reference_unity_quats(q) -> np.ndarray:
    """The slow path through body.rotations and body.frames, float64."""
    q = rotations.quat_normalize(torch.as_tensor(np.asarray(q, dtype=np.float64)))
    return frames.model_to_unity_quat(q).numpy()


# -- the committed vectors ----------------------------------------------------------------

def test_vectors_are_what_the_generator_writes(tmp_path):
    written = {p.name: p.read_bytes() for p in V.write(tmp_path)}
    committed = {p.name: p.read_bytes() for p in VECTORS.iterdir()}
    assert sorted(written) == sorted(committed)
    for name, data in written.items():
        assert committed[name] == data, f"{name} is stale: rerun the generator"


def test_every_required_vector_exists():
    names = {e["name"] for e in VALID}
    assert {"hello", "frame_unity", "frame_model", "frame_no_root", "status", "calibration",
            "performers", "ack", "error", "pong", "subscribe", "calibrate", "yaw_reset",
            "set_measurements", "ping"} <= names
    assert len(INVALID) >= 10


@pytest.mark.parametrize("entry", VALID, ids=lambda e: e["name"])
def test_vector_matches_its_json_twin_and_reencodes(entry):
    data = (VECTORS / f"{entry['name']}.msgpack").read_bytes()
    twin = json.loads((VECTORS / f"{entry['name']}.json").read_text())
    assert msgpack.unpackb(data) == twin
    if entry["reencodes"]:
        again = msgpack.packb(twin, use_bin_type=True,
                              use_single_float=entry["floats"] == "float32")
        assert again == data


@pytest.mark.parametrize("entry", [e for e in VALID if e["from"] == "client"],
                         ids=lambda e: e["name"])
def test_client_vectors_decode(entry):
    cmd = P.decode_client((VECTORS / f"{entry['name']}.msgpack").read_bytes())
    expected = V.client_commands().get(entry["name"]) or {
        "subscribe_minimal": P.Subscribe(),
        "set_measurements_float32": P.SetMeasurements(
            1, (0, float(np.float32(1.75)), float(np.float32(0.5)), float(np.float32(0.85)))),
        "ping_wide_ints": P.Ping(42, id=6),
    }[entry["name"]]
    assert cmd == expected


@pytest.mark.parametrize("entry", INVALID, ids=lambda e: e["name"])
def test_invalid_vectors_give_their_error(entry):
    data = (VECTORS / f"{entry['name']}.invalid.msgpack").read_bytes()
    expected = json.loads((VECTORS / f"{entry['name']}.invalid.json").read_text())
    with pytest.raises(P.ProtocolError) as err:
        P.decode_client(data)
    assert (err.value.code, err.value.id) == (expected["code"], expected["id"])


# -- server messages: exact values ---------------------------------------------------------

def test_frame_values_in_both_conventions():
    pose = V.sample_pose()
    unity = msgpack.unpackb(P.encode_frame(pose, "unity"))
    model = msgpack.unpackb(P.encode_frame(pose, "model"))
    assert list(unity) == ["type", "performer", "seq", "t_us", "rotations", "root_position",
                           "flags", "latency_us"]
    assert (unity["performer"], unity["seq"], unity["t_us"], unity["flags"],
            unity["latency_us"]) == (0, 1042, 17_366_666, fl.TRANSLATION, 850)
    ref = reference_unity_quats(pose.local_quats).astype(np.float32)
    np.testing.assert_array_equal(np.float32(unity["rotations"]).reshape(24, 4), ref)
    m = np.float32(model["rotations"]).reshape(24, 4)
    np.testing.assert_allclose(m, pose.local_quats / np.linalg.norm(pose.local_quats, axis=1,
                                                                    keepdims=True), atol=1e-7)
    np.testing.assert_allclose(np.linalg.norm(m, axis=1), 1.0, atol=1e-6)
    assert unity["root_position"] == [float(np.float32(v)) for v in (-0.1, 0.95, -0.2)]
    assert model["root_position"] == [float(np.float32(v)) for v in (0.1, 0.95, -0.2)]
    nil = msgpack.unpackb(P.encode_frame(V.sample_pose(root=False)))
    assert nil["root_position"] is None and nil["flags"] == fl.NOT_CALIBRATED | fl.DEGRADED


def test_frame_positions_and_size():
    pose = V.sample_pose()
    size = len(P.encode_frame(pose))
    print(f"frame message: {size} bytes ({len(P.encode_frame(pose, positions=True))} "
          "with positions)")
    assert size < 600
    msg = msgpack.unpackb(P.encode_frame(pose, "unity", positions=True))
    ref = frames.model_to_unity_position(torch.from_numpy(pose.world_positions)).numpy()
    np.testing.assert_array_equal(np.float32(msg["positions"]).reshape(24, 3), ref)


def test_frame_renormalises_and_refuses_bad_poses():
    pose = V.sample_pose()
    pose.local_quats = pose.local_quats * 3.0
    out = np.float32(msgpack.unpackb(P.encode_frame(pose))["rotations"]).reshape(24, 4)
    np.testing.assert_allclose(np.linalg.norm(out, axis=1), 1.0, atol=1e-6)
    for field, value in (("local_quats", np.full((24, 4), np.nan, np.float32)),
                         ("local_quats", np.zeros((24, 4), np.float32)),
                         ("local_quats", np.ones((23, 4), np.float32)),
                         ("root_position", np.array([0.0, np.inf, 0.0], np.float32)),
                         ("flags", 64), ("seq", 1.5)):
        bad = V.sample_pose()
        setattr(bad, field, value)
        with pytest.raises(ValueError):
            P.encode_frame(bad)
    with pytest.raises(ValueError):
        P.encode_frame(V.sample_pose(), "unreal")
    one_nan = V.sample_pose()
    one_nan.local_quats[5, 2] = np.nan
    with pytest.raises(ValueError):
        P.encode_frame(one_nan)


@settings(max_examples=200, deadline=None)
@given(st.lists(st.floats(-10, 10), min_size=4, max_size=4).filter(
    lambda q: sum(c * c for c in q) > 1e-6),
    st.lists(st.floats(-100, 100), min_size=3, max_size=3))
def test_fast_path_equals_frames(q, p):
    np.testing.assert_allclose(P.convert_quats(q, "unity"), reference_unity_quats(q),
                               rtol=0, atol=1e-15)
    ref = frames.model_to_unity_position(torch.tensor(p, dtype=torch.float64)).numpy()
    np.testing.assert_array_equal(P.convert_positions(p, (3,), "unity"), ref)


def test_hello_and_performers():
    people = V.sample_performers()
    hello = msgpack.unpackb(P.encode_hello(people, fps=60.0))
    assert (hello["type"], hello["protocol"], hello["fps"], hello["convention"]) == \
        ("hello", 1, 60.0, "unity")
    assert hello["joints"] == list(JOINT_NAMES) and hello["parents"] == list(PARENTS)
    assert hello["humanoid_bones"] == list(HUMANOID_BONES)
    assert hello["sites"] == list(SENSOR_SITES)
    canon = P.canonical_rest_offsets()
    np.testing.assert_array_equal(np.float32(hello["rest_offsets"]),
                                  np.float32(canon * [-1, 1, 1]))
    assert 0.85 < canon[0, 1] < 1.0 and canon[18, 0] > 0.2  # pelvis height, left upper arm
    alice = hello["performers"][0]
    assert alice["id"] == 0 and alice["name"] == "alice" and alice["calibrated"] is True
    assert alice["measurements"] == {"sex": 1, "height": float(np.float32(1.65)),
                                     "arm": float(np.float32(0.47)),
                                     "leg": float(np.float32(0.78))}
    model = msgpack.unpackb(P.encode_performers(people, "model"))
    assert model["convention"] == "model"
    np.testing.assert_array_equal(np.float32(model["performers"][1]["rest_offsets"]),
                                  np.float32(people[1].rest_offsets))


def test_small_messages_exact():
    sites = [P.SiteStatus("pelvis", "stale", 12.5, 0.75)]
    assert msgpack.unpackb(P.encode_status(3, 60.0, 1.5, True, sites, "holding", 2.0)) == {
        "type": "status", "performer": 3, "fps": 60.0, "latency_ms": 1.5, "degraded": True,
        "sites": [{"site": "pelvis", "state": "stale", "rate_hz": 12.5, "acc": 0.75}],
        "calibration": {"state": "holding", "remaining_s": 2.0}}
    assert msgpack.unpackb(P.encode_calibration(1, "done", 0.0, "ok")) == {
        "type": "calibration", "performer": 1, "state": "done", "remaining_s": 0.0,
        "message": "ok"}
    assert msgpack.unpackb(P.encode_ack(None, "ping")) == {"type": "ack", "id": None,
                                                           "request": "ping"}
    assert msgpack.unpackb(P.encode_error("too_large", "x" * 2000, 5)) == {
        "type": "error", "code": "too_large", "message": "x" * P.MAX_ERROR_TEXT, "id": 5}
    assert P.encode_pong(1, 2) == bytes.fromhex("83a474797065a4706f6e67a4745f757301"
                                                "ab7365727665725f745f757302")
    for bad in (lambda: P.encode_status(0, math.nan, 1.0, False, []),
                lambda: P.encode_status(0, 60.0, 1.0, False, [P.SiteStatus("hand", "stale", 1, 1)]),
                lambda: P.encode_calibration(0, "sleeping"),
                lambda: P.encode_error("oops", "x"),
                lambda: P.encode_ack(1, "explode")):
        with pytest.raises(ValueError):
            bad()


# -- client messages ---------------------------------------------------------------------

ids = st.none() | st.integers(-2**63, 2**64 - 1)
performer_ids = st.integers(0, P.MAX_PERFORMER_ID)
commands = st.one_of(
    st.builds(P.Subscribe, st.none() | st.lists(performer_ids, max_size=8, unique=True).map(tuple),
              st.sampled_from(P.CONVENTIONS), st.booleans(), st.booleans(), ids),
    st.builds(P.Calibrate, performer_ids, st.sampled_from(P.CALIBRATION_POSES),
              st.floats(0.0, 30.0), st.floats(0.5, 30.0), ids),
    st.builds(P.YawReset, performer_ids, ids),
    st.builds(P.SetMeasurements, performer_ids,
              st.tuples(st.sampled_from((0, 1)), st.floats(1.0, 2.5), st.floats(0.2, 1.2),
                        st.floats(0.3, 1.5)), ids),
    st.builds(P.Ping, st.integers(-2**63, 2**64 - 1), ids),
)


@settings(max_examples=300, deadline=None)
@given(commands)
def test_client_round_trip(cmd):
    assert P.decode_client(P.encode_client(cmd)) == cmd


def test_decoder_limits_and_widths():
    with pytest.raises(P.ProtocolError) as e:
        P.decode_client(b"\xff" * (P.MAX_CLIENT_MESSAGE + 1))  # size checked before unpacking
    assert e.value.code == "too_large"
    with pytest.raises(P.ProtocolError) as e:
        P.decode_client(msgpack.packb({"type": "ping", "t_us": 1, "pad": "x" * 5000}))
    assert e.value.code == "bad_message"   # over the unpacker's string limit
    with pytest.raises(P.ProtocolError) as e:
        P.decode_client('{"type": "ping"}')
    assert e.value.code == "bad_message"
    # a uint64 performer id in range, as int64 width; a float64 height
    raw = (b"\x83\xa4type\xa9yaw_reset\xa9performer\xd3" + (7).to_bytes(8, "big")
           + b"\xa2id\xd1" + (-3).to_bytes(2, "big", signed=True))
    assert P.decode_client(raw) == P.YawReset(7, id=-3)
    with pytest.raises(P.ProtocolError) as e:   # bool is not an int
        P.decode_client(msgpack.packb({"type": "yaw_reset", "performer": True, "id": 1}))
    assert (e.value.code, e.value.id) == ("bad_message", 1)
    deep = b"\x91" * 5000 + b"\xc0"
    with pytest.raises(P.ProtocolError):
        P.decode_client(deep)


def _check(data):
    try:
        cmd = P.decode_client(data)
    except P.ProtocolError as e:
        assert e.code in P.ERROR_CODES
        return
    assert type(cmd) in P.COMMAND_TYPES
    for v in (getattr(cmd, "countdown_s", 0.0), getattr(cmd, "hold_s", 1.0),
              *getattr(cmd, "measurements", ())):
        assert math.isfinite(v)


@settings(max_examples=400, deadline=None)
@given(st.binary(max_size=300))
def test_fuzz_random_bytes(data):
    _check(data)


scalars = (st.none() | st.booleans() | st.integers(-2**63, 2**64 - 1) | st.floats()
           | st.text(max_size=12) | st.binary(max_size=8))
values = st.recursive(scalars, lambda inner: st.lists(inner, max_size=4)
                      | st.dictionaries(st.text(max_size=8), inner, max_size=4), max_leaves=12)
keys = st.sampled_from(["type", "id", "performer", "performers", "convention", "status",
                        "positions", "pose", "countdown_s", "hold_s", "measurements", "t_us",
                        "sex", "height", "arm", "leg"])
messages = st.dictionaries(keys, values | st.sampled_from(list(P.COMMAND_TYPES.values())),
                           max_size=6)


@pytest.mark.slow
@settings(max_examples=400, deadline=None)
@given(messages, st.booleans())
def test_fuzz_structured(msg, single):
    try:
        data = msgpack.packb(msg, use_single_float=single)
    except OverflowError:  # a float beyond float32's range
        data = msgpack.packb(msg)
    _check(data)


@settings(max_examples=300, deadline=None)
@given(st.sampled_from([e["name"] for e in VALID if e["from"] == "client"]),
       st.integers(0, 200), st.integers(0, 255))
def test_fuzz_mutated_vectors(name, pos, byte):
    data = bytearray((VECTORS / f"{name}.msgpack").read_bytes())
    data[pos % len(data)] = byte
    _check(bytes(data))
    _check(bytes(data[: pos % len(data)]))
