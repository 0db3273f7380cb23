"""VMC and VRChat OSC outputs, sent over real UDP on 127.0.0.1 and parsed by an independent
receiver (python-osc's asyncio server and dispatcher)."""

import asyncio
import socket

import numpy as np
import pytest
import torch
from hypothesis import example, given, settings, strategies as st
from pythonosc.dispatcher import Dispatcher
from pythonosc.osc_bundle_builder import IMMEDIATELY, OscBundleBuilder
from pythonosc.osc_message import OscMessage
from pythonosc.osc_message_builder import OscMessageBuilder
from pythonosc.osc_server import AsyncIOOSCUDPServer

from fip_bridge.body import frames, rotations
from fip_bridge.body.joints import HUMANOID_BONES, JOINT_INDEX, PARENTS
from fip_bridge.outputs import pose as fl
from fip_bridge.outputs import vmc, vrchat
from fip_bridge.outputs.vectors import sample_performers, sample_pose



async def _collect(send, expected: int):
    """Open a python-osc receiver on a free port, call ``send(port)``, wait for ``expected``
    messages; returns [(address, args)] and the datagram sizes."""
    got, sizes = [], []
    disp = Dispatcher()
    disp.set_default_handler(lambda address, *args: got.append((address, args)))
    loop = asyncio.get_running_loop()
    server = AsyncIOOSCUDPServer(("127.0.0.1", 0), disp, loop)
    transport, protocol = await server.create_serve_endpoint()
    inner = protocol.datagram_received  # python-osc parses; we only note each size
    protocol.datagram_received = lambda data, addr: (sizes.append(len(data)), inner(data, addr))
    try:
        await send(transport.get_extra_info("sockname")[1])
        for _ in range(200):  # a bounded wait for delivery, not a timing assertion
            if len(got) >= expected:
                break
            await asyncio.sleep(0.01)
    finally:
        transport.close()
    return got, sizes


def parsed(dgrams):
    """(address, params) of message datagrams, parsed by python-osc."""
    return [(m.address, m.params) for m in map(OscMessage, dgrams)]


def unity_quat(q) -> np.ndarray:
    q = rotations.quat_normalize(torch.as_tensor(np.asarray(q, dtype=np.float64)))
    return frames.model_to_unity_quat(q).numpy()


def unity_pos(p) -> np.ndarray:
    return frames.model_to_unity_position(torch.as_tensor(np.asarray(p, dtype=np.float64))).numpy()


def test_vmc_over_udp():
    pose, offsets = sample_pose(), sample_performers()[0].rest_offsets

    async def send(port):
        out = await vmc.VMCOutput.open("127.0.0.1", port, max_hz=None)
        assert out.submit(pose, offsets, 12.5)
        await asyncio.sleep(0)
        out.close()

    got, sizes = asyncio.run(_collect(send, 22 + 3))
    assert len(got) == 25 and len(sizes) == 2 and all(s <= vmc.MAX_DATAGRAM < 1500 for s in sizes)
    print(f"VMC frame: {len(sizes)} bundles, {sizes} bytes")
    assert got[0][0] == "/VMC/Ext/Root/Pos" and got[0][1][0] == "root"
    np.testing.assert_allclose(got[0][1][1:4], unity_pos(pose.root_position - offsets[0]),
                               atol=1e-6)
    assert got[0][1][4:] == (0.0, 0.0, 0.0, 1.0)
    bones = [(args[0], np.array(args[1:4]), np.array(args[4:])) for a, args in got
             if a == "/VMC/Ext/Bone/Pos"]
    assert [b[0] for b in bones] == [n for n in HUMANOID_BONES if n is not None]
    for name, pos, xyzw in bones:
        j = HUMANOID_BONES.index(name)
        np.testing.assert_allclose(pos, unity_pos(offsets[j]), atol=1e-6)
        ref = unity_quat(pose.local_quats[j])
        np.testing.assert_allclose(np.r_[xyzw[3], xyzw[:3]], ref, atol=1e-7)
    assert got[-2] == ("/VMC/Ext/OK", (1, 3, 0, 1))  # loaded, calibrated, normal, tracking ok
    assert got[-1] == ("/VMC/Ext/T", (12.5,))


def test_vmc_with_the_vmcp_library():
    """A second independent receiver: the PyPI ``vmcp`` package (AGPL, test-only, optional:
    ``pip install vmcp "osc4py3<1.0.4"``), which also checks bone names against its enum."""
    pytest.importorskip("osc4py3")
    vmcp_osc = pytest.importorskip("vmcp.osc")
    from vmcp.events import BoneTransformEvent, RootTransformEvent, StateEvent, RelativeTimeEvent
    from vmcp.facades import on_receive
    from vmcp.osc.backend.osc4py3 import as_eventloop

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:  # a free port for vmcp
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    pose, offsets = sample_pose(), sample_performers()[0].rest_offsets
    events = []
    osc = vmcp_osc.OSC(as_eventloop)
    with osc.open():
        rx = osc.create_receiver("127.0.0.1", port, "fip-test")
        for kind in (RootTransformEvent, BoneTransformEvent, StateEvent, RelativeTimeEvent):
            on_receive(rx, kind, events.append)
        rx.open()

        async def main():
            out = await vmc.VMCOutput.open("127.0.0.1", port, max_hz=None)
            out.submit(pose, offsets, 2.0)
            for _ in range(200):  # bounded wait for delivery
                osc.run()
                if len(events) >= 25:
                    break
                await asyncio.sleep(0.01)
            out.close()

        asyncio.run(main())
    bones = [e for e in events if isinstance(e, BoneTransformEvent)]
    assert [b.joint.value for b in bones] == [n for n in HUMANOID_BONES if n is not None]
    for b in bones:
        r = b.rotation
        want = unity_quat(pose.local_quats[HUMANOID_BONES.index(b.joint.value)])
        np.testing.assert_allclose([r.w, r.x, r.y, r.z], want, atol=1e-7)
    state = [e for e in events if isinstance(e, StateEvent)][0]
    assert (state.model_state.value, state.calibration_state.value,
            state.tracking_state.value) == (1, 3, 1)
    assert [e.delta for e in events if isinstance(e, RelativeTimeEvent)] == [2.0]


def test_vmc_local_rotations_compose_to_the_world_pose():
    """Composed down the Unity hierarchy, the sent local rotations give the pose's global
    rotations converted to Unity: the hierarchy and the convention agree."""
    pose = sample_pose()
    msgs = parsed(vmc.vmc_messages(pose, sample_performers()[0].rest_offsets, 0.0))
    local = {p[0]: np.array(p[4:]) for a, p in msgs if a == "/VMC/Ext/Bone/Pos"}
    glob = {}
    for j, name in vmc.BONES:
        q = torch.tensor(np.r_[local[name][3], local[name][:3]])
        parent = PARENTS[j]
        glob[j] = q if parent < 0 else rotations.quat_mul(glob[parent], q)
        want = unity_quat(pose.global_quats[j])
        got = rotations.quat_canonical(glob[j]).numpy()
        np.testing.assert_allclose(got, rotations.quat_canonical(torch.tensor(want)).numpy(),
                                   atol=2e-6)


def test_vmc_flags_bundles_and_rate_cap():
    pose, off = sample_pose(), sample_performers()[0].rest_offsets
    pose.flags = fl.CALIBRATING | fl.DEGRADED
    assert ("/VMC/Ext/OK", [1, 2, 0, 0]) in parsed(vmc.vmc_messages(pose, off, 0.0))
    pose.flags, pose.root_position = fl.NOT_CALIBRATED, None
    msgs = vmc.vmc_messages(pose, off, 0.0)
    assert parsed(msgs)[0][1][1:4] == [0.0, 0.0, 0.0]
    assert ("/VMC/Ext/OK", [1, 0, 0, 1]) in parsed(msgs)
    small = vmc.encode_vmc(pose, off, 0.0, max_bytes=600)
    assert len(small) >= 3 and all(len(b) <= 600 for b in small)
    with pytest.raises(ValueError):
        vmc.pack_bundles(msgs, max_bytes=40)
    bad = sample_pose()
    bad.local_quats[3] = np.nan
    with pytest.raises(ValueError):
        vmc.encode_vmc(bad, off, 0.0)
    cap = vmc.RateCap(60.0)
    assert sum(cap.ready(k / 120) for k in range(240)) == 120 and cap.dropped == 120
    cap = vmc.RateCap(60.0)   # frames at the cap's own rate all pass, float error or not
    assert all(cap.ready(k / 60) for k in range(600))
    cap = vmc.RateCap(60.0)   # after a gap: one frame, no burst
    assert [cap.ready(t) for t in (0.0, 5.0, 5.001, 5.0167)] == [True, True, False, True]


# What VRChat's OSC-trackers page names (hip, chest, feet, knees, elbows) and the bones
# SlimeVR-Server turns those trackers with, written out here independently of the module:
# tracker id -> (joint it sits on, joint whose world rotation it carries).
VRCHAT_DOCUMENTED = {"1": ("pelvis", "pelvis"), "2": ("L_ankle", "L_ankle"),
                     "3": ("R_ankle", "R_ankle"), "4": ("L_knee", "L_hip"),
                     "5": ("R_knee", "R_hip"), "6": ("spine3", "spine3"),
                     "7": ("L_elbow", "L_shoulder"), "8": ("R_elbow", "R_shoulder")}


def _check_trackers(got, pose, expected: dict):
    positions = {a: args for a, args in got if a.endswith("/position")}
    angles = {a: args for a, args in got if a.endswith("/rotation")}
    assert sorted(positions) == sorted(f"/tracking/trackers/{t}/position" for t in expected)
    for tracker, (pjoint, rjoint) in expected.items():
        np.testing.assert_allclose(positions[f"/tracking/trackers/{tracker}/position"],
                                   unity_pos(pose.world_positions[JOINT_INDEX[pjoint]]), atol=1e-6)
        x, y, z = angles[f"/tracking/trackers/{tracker}/rotation"]  # Unity: Z, then X, then Y
        m = rotations.euler_to_matrix(torch.tensor([y, x, z], dtype=torch.float64), "YXZ")
        want = frames.model_to_unity_matrix(rotations.quat_to_matrix(
            torch.tensor(pose.global_quats[JOINT_INDEX[rjoint]], dtype=torch.float64)))
        np.testing.assert_allclose(m.numpy(), want.numpy(), atol=1e-5)


def test_vrchat_over_udp():
    """The default set, received by python-osc: knees carry the thighs' rotation and elbows
    the upper arms' (as SlimeVR-Server sends them), feet, hip and chest their own."""
    pose = sample_pose()

    async def send(port):
        out = await vrchat.VRChatOutput.open("127.0.0.1", port, max_hz=None, head=True)
        assert out.submit(pose, None, 0.0)
        await asyncio.sleep(0)
        out.close()

    got, sizes = asyncio.run(_collect(send, 18))
    assert len(got) == 18 and max(sizes) < 1500
    _check_trackers([m for m in got if "/head/" not in m[0]], pose, VRCHAT_DOCUMENTED)
    assert {a for a, _ in got if "/head/" in a} == {"/tracking/trackers/head/position",
                                                   "/tracking/trackers/head/rotation"}
    bundled = vrchat.encode_vrchat(pose, head=True, bundle=True)
    assert len(bundled) == 1 and len(bundled[0]) < 1500


def test_vrchat_with_osc4py3_a_second_decoder():
    """The same frame decoded by osc4py3 (an OSC implementation unrelated to python-osc):
    every message is a 3-float ``,fff`` as VRChat's page specifies, values as documented."""
    osc = pytest.importorskip("osc4py3.oscbuildparse")
    pose = sample_pose()

    async def main():
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as rx:
            rx.bind(("127.0.0.1", 0))
            rx.settimeout(2)
            out = await vrchat.VRChatOutput.open("127.0.0.1", rx.getsockname()[1], max_hz=None)
            assert out.submit(pose, None, 0.0)
            await asyncio.sleep(0.05)
            got = [rx.recv(2048) for _ in range(18)]   # 8 trackers and the head
            out.close()
        return got

    msgs = [osc.decode_packet(d) for d in asyncio.run(main())]
    assert all(m.typetags == ",fff" for m in msgs)
    got = [(m.addrpattern, tuple(m.arguments)) for m in msgs]
    _check_trackers([m for m in got if "/head/" not in m[0]], pose, VRCHAT_DOCUMENTED)


def test_vrchat_trackers_are_configurable_from_the_command_line_spec():
    from fip_bridge.server.config import ConfigError, _endpoint, parse_spec
    d = _endpoint(parse_spec("vrchat:trackers=hip+left_knee+right_knee,port=9000"), "--output", 0)
    assert d["trackers"] == ("hip", "left_knee", "right_knee")

    async def send(port):
        out = await vrchat.VRChatOutput.open("127.0.0.1", port, max_hz=None, parts=d["trackers"])
        assert out.submit(pose, None, 0.0)
        await asyncio.sleep(0)
        out.close()

    pose = sample_pose()
    got, _ = asyncio.run(_collect(send, 8))
    got = [m for m in got if "/head/" not in m[0]]
    _check_trackers(got, pose, {"1": VRCHAT_DOCUMENTED["1"], "2": VRCHAT_DOCUMENTED["4"],
                                "3": VRCHAT_DOCUMENTED["5"]})
    with pytest.raises(ConfigError, match="left_shin.*parts are hip, chest"):
        _endpoint(parse_spec("vrchat:trackers=hip+left_shin"), "--output", 0)


def test_vmc_time_counts_from_the_server_start():
    """/VMC/Ext/T is seconds since the output opened (t0), not the raw clock: a machine up
    for days (t = 400,000 s) still sends 2.5 exactly, which float32 would round otherwise."""
    pose, offsets = sample_pose(), sample_performers()[0].rest_offsets
    t0 = 400_000.123

    async def send(port):
        out = await vmc.VMCOutput.open("127.0.0.1", port, max_hz=None, t0=t0)
        assert out.submit(pose, offsets, t0 + 2.5)
        await asyncio.sleep(0)
        out.close()

    got, _ = asyncio.run(_collect(send, 25))
    assert dict(got)["/VMC/Ext/T"] == (2.5,)
    assert abs(float(np.float32(t0 + 2.5)) - (t0 + 2.5)) > 1e-3  # what the raw clock loses


def test_vrchat_hip_is_the_pelvis():
    pose = sample_pose()
    msgs = dict(parsed(vrchat.vrchat_messages(pose, head=False)))
    assert len(msgs) == 16 and "/tracking/trackers/head/position" not in msgs
    np.testing.assert_allclose(msgs["/tracking/trackers/1/position"],
                               unity_pos(pose.world_positions[0]), atol=1e-6)


def _built(address, *args):
    b = OscMessageBuilder(address=address)
    for a in args:
        b.add_arg(a, arg_type="s" if isinstance(a, str) else "i" if isinstance(a, int) else "f")
    return b.build()


def test_fast_messages_equal_python_osc_builders():
    """The per-frame templates and bundles are byte-for-byte what python-osc's builders make."""
    pose, off = sample_pose(), sample_performers()[0].rest_offsets
    for dgrams in (vmc.vmc_messages(pose, off, 3.25), vrchat.vrchat_messages(pose, head=True)):
        for dgram, (address, params) in zip(dgrams, parsed(dgrams)):
            assert _built(address, *params).dgram == dgram
    msgs = vmc.vmc_messages(pose, off, 3.25)
    bundles = vmc.encode_vmc(pose, off, 3.25)
    first = 0
    for bundle in bundles:
        b = OscBundleBuilder(IMMEDIATELY)
        n = 0
        while first + n < len(msgs) and b.build().size + 4 + len(msgs[first + n]) <= 1472:
            b.add_content(OscMessage(msgs[first + n]))
            n += 1
        assert b.build().dgram == bundle
        first += n
    assert first == len(msgs) and len(bundles) == 2


quats = st.lists(st.floats(-1, 1), min_size=4, max_size=4).filter(
    lambda q: sum(c * c for c in q) > 1e-3)


@settings(max_examples=300, deadline=None)
@given(quats)
@example([0.0, 0.0, 1.0, 1.0])            # x = 90 deg: gimbal lock
@example([1.0, 1.0 - 1e-9, 0.0, 0.0])     # just off it
@example([0.5, -0.5, 0.5, -0.5])
def test_unity_euler_inverts_rotations_euler(q):
    m = rotations.quat_to_matrix(torch.tensor(q, dtype=torch.float64))
    x, y, z = vrchat.unity_euler_degrees(m.numpy())
    assert -90.0 <= x <= 90.0
    back = rotations.euler_to_matrix(torch.tensor([y, x, z], dtype=torch.float64), "YXZ")
    # near gimbal lock float64 itself limits the decomposition to ~sqrt(eps); VRChat gets float32
    np.testing.assert_allclose(back.numpy(), m.numpy(), atol=1e-7)


@settings(max_examples=200, deadline=None)
@given(quats)
def test_numpy_quat_matrices_equal_rotations(q):
    q = rotations.quat_normalize(torch.tensor(q, dtype=torch.float64))
    # equal to a few ulps (rotations.quat_to_matrix normalises once more)
    np.testing.assert_allclose(vrchat.quat_matrices(q.numpy()),
                               rotations.quat_to_matrix(q).numpy(), rtol=0, atol=1e-14)


@pytest.mark.parametrize("xyz", [(90.0, 30.0, 0.0), (-90.0, -40.0, 0.0), (10.0, 20.0, 30.0),
                                 (0.0, 90.0, 0.0), (0.0, 0.0, 0.0), (-45.0, 170.0, -120.0)])
def test_unity_euler_known_angles(xyz):
    x, y, z = xyz
    m = rotations.euler_to_matrix(torch.tensor([y, x, z], dtype=torch.float64), "YXZ").numpy()
    np.testing.assert_allclose(vrchat.unity_euler_degrees(m), xyz, atol=1e-9)
    if xyz == (0.0, 90.0, 0.0):  # Unity: a yaw of +90 turns forward (+Z) to the right (+X)
        np.testing.assert_allclose(m @ [0, 0, 1], [1, 0, 0], atol=1e-12)
