"""End to end over real sockets on 127.0.0.1: each input into a live server, a WebSocket
client receiving frames, and those frames equal to an offline run of the engine on the
samples the server recorded (the engine with the recorded arrival and step times)."""

from __future__ import annotations

import asyncio
import socket

import numpy as np
import pytest
import serial
from pythonosc.osc_bundle import OscBundle

from fip_bridge.sensors.wire import fipudp, osc, serial_line, slimevr
from fip_bridge.server.demo_clip import DEMO_PATH
from fip_bridge.server.recording import iter_records, record_samples
from server_fixtures import (SITES, Server, Socat, WsClient, assert_frames_equal, config,
                             load_stream, motion, needs_socat, offline_poses, until)

N = 50  # frames sent per session (~0.8 s at 60 Hz)


async def session(tmp_path, ckpt, inp: dict, send, expect_samples: int, runner: str = "fast",
                  **cfg_kw):
    """Start a server with one input, connect a client, ``send``, wait for the samples,
    stop; -> (client, recording path, config, server)."""
    cfg = config(inputs=[inp], **cfg_kw)
    rec = tmp_path / "live.fiprec"
    server = Server(cfg, load_stream(str(ckpt), runner), recording=rec)
    await server.start()
    try:
        async with WsClient(server.port) as client:
            await send(server)
            await until(lambda: server.engine.stats["samples"] >= expect_samples, 30)
            await asyncio.sleep(0.15)  # the last frames reach the client
            server.sent = [(c.sent, c.sent_direct) for c in server.clients]
    finally:
        await server.stop()
    return client, rec, cfg, server


def check(client, rec, cfg, ckpt, min_frames: int) -> None:
    assert client.hello["type"] == "hello" and client.hello["protocol"] == 1
    frames = client.frames(0)
    assert len(frames) >= min_frames
    seqs = [f["seq"] for f in frames]
    assert seqs == sorted(seqs) and len(set(seqs)) == len(seqs)
    assert_frames_equal(frames, offline_poses(rec, cfg, ckpt))


def udp_socket():
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    return s


@pytest.mark.slow
def test_udp_input_to_websocket_and_vmc(tmp_path, ckpt):
    vmc_rx = udp_socket()
    vmc_rx.settimeout(10.0)

    async def send(server):
        await until(lambda: "udp" in server.input_addrs)
        addr = server.input_addrs["udp"]
        with udp_socket() as s:
            for k in range(N):
                sensors = [(i, *motion(k, i), k * 16667) for i in range(6)]
                s.sendto(fipudp.encode_packet(k, 0, sensors), addr)
                await asyncio.sleep(1 / 60)

    vmc = {"type": "vmc", "name": "vmc", "host": "127.0.0.1", "port": vmc_rx.getsockname()[1]}
    client, rec, cfg, server = asyncio.run(session(
        tmp_path, ckpt, {"type": "udp", "name": "udp", "port": 0}, send, N * 6, outputs=[vmc]))
    check(client, rec, cfg, ckpt, N // 4)
    # a reading client's frames go straight to its socket, not through its send task
    (sent, direct), = server.sent
    assert direct >= len(client.frames(0)) // 2 and direct <= sent
    # the VMC datagrams parse with python-osc, an independent decoder
    addresses = set()
    for _ in range(5):
        data = vmc_rx.recv(2048)
        assert len(data) <= 1472
        addresses |= {m.address for m in OscBundle(data) if hasattr(m, "address")}
    vmc_rx.close()
    assert "/VMC/Ext/Bone/Pos" in addresses or "/VMC/Ext/Root/Pos" in addresses


@pytest.mark.slow
@pytest.mark.parametrize("keep_warm", [True, False])
def test_keep_warm_runs_the_model_before_each_frame_and_changes_no_pose(tmp_path, ckpt, keep_warm):
    """The server's default runner (the fused ONNX frame) with ``keep_warm``: one throwaway
    model run before each frame (sensors at 60 Hz from a socket), and the frames still equal
    the offline engine's, which never warms."""
    async def send(server):
        await until(lambda: "udp" in server.input_addrs)
        with udp_socket() as s:
            for k in range(N):
                sensors = [(i, *motion(k, i), k * 16667) for i in range(6)]
                s.sendto(fipudp.encode_packet(k, 0, sensors), server.input_addrs["udp"])
                await asyncio.sleep(1 / 60)

    client, rec, cfg, server = asyncio.run(session(
        tmp_path, ckpt, {"type": "udp", "name": "udp", "port": 0}, send, N * 6, runner="onnx",
        keep_warm=keep_warm))
    frames = client.frames(0)
    assert len(frames) >= N // 4
    assert_frames_equal(frames, offline_poses(rec, cfg, ckpt, "onnx"))
    warm = server.stats["warm_runs"]
    # (loose: on a loaded machine a frame can come before its warm-up's timer fires)
    assert (warm >= len(frames) // 2) if keep_warm else warm == 0, (warm, len(frames))


@pytest.mark.slow
def test_a_stalled_clients_frames_are_encoded_after_a_reading_clients(tmp_path, ckpt):
    """A client that stopped reading (positions subscribed, a 2 KiB receive window) must not
    delay a reading client's frames: once its backlog builds, its group is
    encoded after the reading client's frames have gone out. Seen by wrapping the server's
    real encoder to log which group each call serves; 12 performers, so the stalled
    client's socket fills within a second."""
    from fip_bridge.server.bench import _stalled_client
    from fip_bridge.server.config import DEFAULT_MEASUREMENTS, PerformerConfig, default_sites
    n_perf, calls = 12, []   # calls: (frame, positions, the stalled client has a backlog)

    async def send(server):
        stall = _stalled_client(server.port)
        real = server._encoder.encode

        def logged(poses, convention="unity", positions=False):
            calls.append((poses[0].t_us if poses else None, positions,
                          any(c.positions and c.queue for c in server.clients)))
            return real(poses, convention, positions)
        server._encoder.encode = logged
        await until(lambda: "udp" in server.input_addrs and len(server.clients) == 2)
        try:
            with udp_socket() as s:
                for k in range(2 * N):
                    for pid in range(n_perf):
                        sensors = [(i, *motion(k + pid, i), k * 16667) for i in range(6)]
                        s.sendto(fipudp.encode_packet(k, pid, sensors), server.input_addrs["udp"])
                    await asyncio.sleep(1 / 60)
        finally:
            stall.close()

    performers = [PerformerConfig(i, f"p{i}", dict(DEFAULT_MEASUREMENTS), default_sites(i))
                  for i in range(n_perf)]
    # every sample: the sender shares this loop with a server stepping 12 performers, and the
    # input's 1 MiB receive buffer holds what arrives during a step (Linux's default 208 KiB
    # lost 39% of them on a 2 GHz Skylake)
    client, rec, cfg, server = asyncio.run(session(
        tmp_path, ckpt, {"type": "udp", "name": "udp", "port": 0}, send, 2 * N * 6 * n_perf,
        performers=performers))
    frames: dict[int, list[tuple[bool, bool]]] = {}
    for t, pos, backlog in calls:
        frames.setdefault(t, []).append((pos, backlog))
    # frames the stalled client was stuck through (a backlog at both calls): the reading
    # client's group (no positions) is encoded and sent first
    stuck = [f for f in frames.values() if len(f) == 2 and f[0][1] and f[1][1]]
    assert len(stuck) > N // 2, "the stalled client never built a backlog"
    assert all(not f[0][0] and f[1][0] for f in stuck), stuck[:5]
    assert all(len(client.frames(p)) >= N for p in range(n_perf))


@pytest.mark.slow
def test_osc_input(tmp_path, ckpt):
    async def send(server):
        await until(lambda: "osc" in server.input_addrs)
        with udp_socket() as s:
            for k in range(N):
                s.sendto(osc.encode_bundle("0", [(SITES[i], *motion(k, i)) for i in range(6)]),
                         server.input_addrs["osc"])
                await asyncio.sleep(1 / 60)

    client, rec, cfg, _ = asyncio.run(session(
        tmp_path, ckpt, {"type": "osc", "name": "osc", "port": 0}, send, N * 6))
    check(client, rec, cfg, ckpt, N // 4)


@pytest.mark.slow
def test_osc_calibrate_and_yaw_reset_commands(tmp_path, ckpt):
    """/fip/<token>/calibrate over real UDP: the token maps to the performer whose sites map
    "<token>/<site>" (here performer 1, "alice"), and every WebSocket client sees the
    calibration run as if a client had sent ``calibrate``."""
    from pythonosc.osc_message_builder import OscMessageBuilder

    from fip_bridge.server.config import DEFAULT_MEASUREMENTS, PerformerConfig, default_sites

    def msg(addr, *args):
        m = OscMessageBuilder(addr)
        for a in args:
            m.add_arg(a)
        return m.build().dgram

    alice = {("osc", f"alice/{site}"): i for i, site in enumerate(SITES)}
    performers = [PerformerConfig(0, "p0", dict(DEFAULT_MEASUREMENTS), default_sites(0)),
                  PerformerConfig(1, "alice", dict(DEFAULT_MEASUREMENTS), alice)]
    still = osc.encode_bundle("alice", [(SITES[i], *motion(0, i)) for i in range(6)])

    async def main():
        server = Server(config(inputs=[{"type": "osc", "name": "osc", "port": 0}],
                               performers=performers), load_stream(str(ckpt)))
        await server.start()
        try:
            async with WsClient(server.port) as c:
                await until(lambda: "osc" in server.input_addrs)
                addr = server.input_addrs["osc"]
                with udp_socket() as s:
                    for k in range(90):
                        if k == 5:
                            s.sendto(msg("/fip/nobody/calibrate"), addr)       # no such sensors
                            s.sendto(msg("/fip/alice/calibrate", "apose"), addr)  # not a pose
                            s.sendto(msg("/fip/alice/calibrate", "tpose", -1.0), addr)  # malformed
                            s.sendto(msg("/fip/alice/calibrate", "npose", 0.0, 0.5), addr)
                        if k == 80:
                            s.sendto(msg("/fip/alice/yaw_reset"), addr)
                        s.sendto(still, addr)
                        await asyncio.sleep(1 / 60)
                await until(lambda: server.stats["input_commands"] >= 2, 10)
                await until(lambda: any(m["type"] == "performers" for m in c.messages), 10)
        finally:
            await server.stop()
        return c, server

    c, server = asyncio.run(main())
    cal = [m for m in c.messages if m["type"] == "calibration"]
    assert cal and {m["performer"] for m in cal} == {1}
    states = [m["state"] for m in cal]
    assert states[0] == "countdown" and "done" in states, states
    perf = {p["id"]: p for p in [m for m in c.messages if m["type"] == "performers"][-1]["performers"]}
    assert perf[1]["calibrated"] is True and perf[0]["calibrated"] is False
    assert server.stats["input_commands"] == 2 and server.stats["bad_commands"] == 2
    assert sum(p.stats["malformed"] for p in server.parsers["osc"]) == 1


@pytest.mark.slow
def test_slimevr_input(tmp_path, ckpt):
    macs = [bytes([0x0A, 0x0B, 0x0C, 0x0D, 0x0E, i]) for i in range(6)]
    from fip_bridge.server.config import PerformerConfig, DEFAULT_MEASUREMENTS
    sites = {("slimevr", ":".join(f"{b:02X}" for b in m) + ":0"): i for i, m in enumerate(macs)}
    perf = PerformerConfig(0, "slime", dict(DEFAULT_MEASUREMENTS), sites)

    async def send(server):
        await until(lambda: "slimevr" in server.input_addrs)
        addr = server.input_addrs["slimevr"]
        loop = asyncio.get_running_loop()
        socks = [udp_socket() for _ in macs]
        try:
            for s, mac in zip(socks, macs):
                s.setblocking(False)
                s.sendto(slimevr.encode_handshake(0, mac), addr)
                reply = await asyncio.wait_for(loop.sock_recv(s, 2048), 5)
                assert reply[1:13] == b"Hey OVR =D 5"
            n = 1
            for k in range(N):
                for i, s in enumerate(socks):
                    q, a = motion(k, i)
                    s.sendto(slimevr.encode_rotation(n, 0, (q[1], q[2], q[3], q[0])), addr)
                    s.sendto(slimevr.encode_acceleration(n + 1, 0, a), addr)
                n += 2
                await asyncio.sleep(1 / 60)
        finally:
            for s in socks:
                s.close()

    client, rec, cfg, _ = asyncio.run(session(
        tmp_path, ckpt, {"type": "slimevr", "name": "slimevr", "port": 0}, send, N * 6 - 6,
        performers=[perf]))
    check(client, rec, cfg, ckpt, N // 4)


@pytest.mark.slow
@needs_socat
def test_serial_line_input_through_a_pty(tmp_path, ckpt):
    socat = Socat(tmp_path)
    socat.start()
    status = []

    async def send(server):
        await until(lambda: "connected" in status)
        with serial.Serial(socat.b) as w:
            for k in range(N):
                w.write(b"".join(serial_line.encode_line(SITES[i], *motion(k, i), k * 16.667)
                                 for i in range(6)))
                w.flush()
                await asyncio.sleep(1 / 60)

    try:
        client, rec, cfg, _ = asyncio.run(session(
            tmp_path, ckpt, {"type": "serial", "name": "serial", "port": socat.a,
                             "on_status": status.append}, send, N * 6))
    finally:
        socat.stop()
    check(client, rec, cfg, ckpt, N // 4)


@pytest.mark.slow
def test_replay_input_plays_a_recording_exactly(tmp_path, ckpt):
    async def send(server):
        await until(lambda: "replay" in server.input_addrs)

    n_samples = sum(len(r["d"]) for r in iter_records(DEMO_PATH) if r["k"] == "s")
    inp = {"type": "replay", "name": "replay", "path": str(DEMO_PATH), "speed": 8.0}
    client, rec, cfg, _ = asyncio.run(session(tmp_path, ckpt, inp, send, n_samples))
    check(client, rec, cfg, ckpt, 30)
    # the live server received the recording's samples bit for bit, in order
    src = [s for r in iter_records(DEMO_PATH) if r["k"] == "s" for s in record_samples(r)]
    got = [s for r in iter_records(rec) if r["k"] == "s" for s in record_samples(r)]
    assert got == src
    assert np.isfinite([f["rotations"] for f in client.frames()]).all()


@pytest.mark.slow
def test_commands_apply_live_and_calibration_is_saved_and_reloaded(tmp_path, ckpt):
    from fip_bridge.outputs.protocol import Calibrate, SetMeasurements, Subscribe, YawReset
    cal_dir = tmp_path / "cal"
    inp = {"type": "replay", "name": "replay", "path": str(DEMO_PATH)}

    async def main():
        server = Server(config(inputs=[inp], calibration_dir=str(cal_dir)), load_stream(str(ckpt)))
        await server.start()
        try:
            async with WsClient(server.port) as c:
                assert c.hello["performers"][0]["calibrated"] is False
                await until(lambda: server.stats["steps"] > 3, 30)
                await c.send(Subscribe([0], "model", status=True, id=1))
                await c.send(Calibrate(0, "tpose", countdown_s=0.0, hold_s=1.0, id=2))
                await until(lambda: (cal_dir / "performer-0.json").is_file(), 30)
                await c.send(YawReset(0, id=3))
                await c.send(SetMeasurements(0, (1, 1.66, 0.52, 0.8), id=4))
                await until(lambda: sum(m["type"] == "ack" for m in c.messages) >= 4, 10)
                await until(lambda: any(m["type"] == "status" for m in c.messages), 10)
        finally:
            await server.stop()
        return c

    c = asyncio.run(main())
    kinds = [m["type"] for m in c.messages]
    assert {"ack", "calibration", "performers", "frame", "status"} <= set(kinds)
    states = [m["state"] for m in c.messages if m["type"] == "calibration"]
    assert states[0] == "countdown" and "done" in states
    perf = [m for m in c.messages if m["type"] == "performers"][-1]["performers"][0]
    assert perf["measurements"]["sex"] == 1 and abs(perf["measurements"]["height"] - 1.66) < 1e-6
    assert perf["calibrated"] is True

    async def again():  # a new server picks the saved calibration up
        server = Server(config(calibration_dir=str(cal_dir)), load_stream(str(ckpt)))
        await server.start()
        try:
            async with WsClient(server.port) as c2:
                return c2.hello
        finally:
            await server.stop()
    assert asyncio.run(again())["performers"][0]["calibrated"] is True


@pytest.mark.slow
def test_demo_command_prints_where_to_connect_and_streams(tmp_path, ckpt):
    import subprocess
    import sys
    port = socket.socket()
    port.bind(("127.0.0.1", 0))
    free = port.getsockname()[1]
    port.close()
    r = subprocess.run([sys.executable, "-m", "fip_bridge.cli", "demo", "--checkpoint", str(ckpt),
                        "--seconds", "1", "--port", str(free), "--vmc", "off", "--runner", "fast"],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr[-2000:]
    assert f"ws://127.0.0.1:{free}/ws" in r.stdout and f"http://127.0.0.1:{free}/" in r.stdout
