// Stale frames against a real server (issue 26): a `fip-bridge demo` this test starts on a
// port of its own (DemoServer), frozen with SIGSTOP, resumed, killed with SIGKILL and
// started again on the same port. A game loop (every 5 ms: the "Animator" writes its pose,
// then the AvatarDriver runs, as FipAvatar.LateUpdate does) must show Receiving false within
// the stale timeout each time, with the fallback on the rig: blended back to the Animator's
// pose after SIGSTOP, the last pose held after the kill; and the stream back by itself after
// SIGCONT and the restart.
using System;
using System.Diagnostics;
using System.Threading;
using NUnit.Framework;

namespace FipBridge.Tests
{
    [TestFixture]
    public class StaleLiveTests
    {
        /// <summary>The game loop on a stub rig (no Neck: the head is placed).</summary>
        sealed class Game
        {
            public readonly FipClient Client;
            public readonly AvatarDriver Driver;
            readonly MissingBonesTests.Rig _rig;
            readonly Quat[] _animRot = new Quat[24];
            readonly Vec3[] _animPos = new Vec3[24];
            readonly RetargetOptions _options = new RetargetOptions();
            double _last = FipClient.Now;

            public Game(FipClient client)
            {
                Client = client;
                _rig = MissingBonesTests.RigFrom(MissingBonesTests.HelloOffsets(), new[] { 12 }, Quat.Identity, Vec3.Zero);
                var r = new Retargeter(_rig.Root, _rig.Bones);
                r.CaptureRest();
                Driver = new AvatarDriver(r) { BlendSeconds = 0.2 };
                for (int j = 0; j < 24; j++)
                    if (_rig.Bones[j] != null) { _animRot[j] = Bone(j).LocalRotation; _animPos[j] = Bone(j).LocalPosition; }
            }

            StubTransform Bone(int j) { return (StubTransform)_rig.Bones[j]; }

            public void Tick()
            {
                for (int j = 0; j < 24; j++)   // the Animator's pose (the rest pose), written each frame
                    if (_rig.Bones[j] != null) { Bone(j).LocalRotation = _animRot[j]; Bone(j).LocalPosition = _animPos[j]; }
                double now = FipClient.Now;
                FipSession s = Client.Session;
                int id = Math.Max(0, s.PerformerIdAt(0));
                Driver.Update(s.Buffer(id), now, now - _last, _options, s.RestOffsets(id));
                _last = now;
            }

            /// <summary>Ticks every 5 ms until done; the seconds it took.</summary>
            public double Until(Func<bool> done, double seconds, string what)
            {
                var clock = Stopwatch.StartNew();
                while (true)
                {
                    Tick();
                    if (done()) return clock.Elapsed.TotalSeconds;
                    if (clock.Elapsed.TotalSeconds > seconds) Assert.Fail("timed out after " + seconds + " s waiting for " + what);
                    Thread.Sleep(5);
                }
            }

            /// <summary>Largest angle (deg) between a bone and the Animator's pose.</summary>
            public double FromAnimatorDeg()
            {
                double worst = 0;
                for (int j = 0; j < 24; j++)
                    if (_rig.Bones[j] != null) worst = Math.Max(worst, Quat.Angle(Bone(j).LocalRotation, _animRot[j]) * 180 / Math.PI);
                return worst;
            }

            public Quat[] Pose()
            {
                var q = new Quat[24];
                for (int j = 0; j < 24; j++) if (_rig.Bones[j] != null) q[j] = _rig.Bones[j].Rotation;
                return q;
            }

            public double FromPoseDeg(Quat[] pose)
            {
                double worst = 0;
                for (int j = 0; j < 24; j++)
                    if (_rig.Bones[j] != null) worst = Math.Max(worst, Quat.Angle(_rig.Bones[j].Rotation, pose[j]) * 180 / Math.PI);
                return worst;
            }
        }

        [Test]
        public void AFrozenKilledAndRestartedServerLeavesNoFrozenAvatar()
        {
            string command = DemoServer.Command();
            string log = DemoServer.LogPath("stale");
            int port = DemoServer.FreePort();
            using (var server = new DemoServer(command, port, log))
            using (var client = new FipClient("ws://127.0.0.1:" + port + "/ws"))
            {
                server.Start();
                client.Socket.Backoff.MaxSeconds = 1.0;   // so the restart is found within a second of listening
                client.Start();
                var game = new Game(client);
                double stale = client.Session.StaleSeconds;
                Assert.That(stale, Is.EqualTo(0.25));
                game.Until(() => game.Driver.Receiving && game.Driver.Weight >= 1, 60, "the stream on the rig");
                game.Until(() => game.FromAnimatorDeg() > 5, 30, "a pose away from the Animator's");

                // 1. Frozen (TCP stays up, nothing arrives): stale, then blended back to the Animator.
                server.Signal("STOP");
                double frozen, blendedOut, afterLastFrame;
                try
                {
                    frozen = game.Until(() => !game.Driver.Receiving, 5, "Receiving false after SIGSTOP");
                    // The timeout runs from the last frame's arrival (frames in flight at SIGSTOP still come).
                    PerformerBuffer buf = client.Session.Buffer(client.Session.PerformerIdAt(0));
                    afterLastFrame = FipClient.Now - buf.LastArrivalS;
                    blendedOut = game.Until(() => game.Driver.Weight <= 0, 5, "the blend back to the Animator");
                    Assert.That(game.FromAnimatorDeg(), Is.LessThan(1e-4), "the Animator's pose (to rounding)");
                    Assert.That(client.State, Is.EqualTo(ConnectionState.Connected), "stale long before the 3 s liveness watchdog");
                }
                finally { server.Signal("CONT"); }
                double resumed = game.Until(() => game.Driver.Receiving && game.Driver.Weight >= 1, 10, "the stream after SIGCONT");

                // 2. Killed: the socket closes, the buffers are cleared at once; Hold keeps the pose.
                game.Driver.Fallback = StaleFallback.Hold;
                game.Tick();
                Quat[] last = game.Pose();
                server.Kill();
                double killed = game.Until(() => !game.Driver.Receiving, 5, "Receiving false after SIGKILL");
                PerformerBuffer buffer = client.Session.Buffer(client.Session.PerformerIdAt(0));
                game.Until(() => client.State != ConnectionState.Connected && buffer.Count == 0, 5, "the buffers cleared on disconnect");
                Quat[] held = game.Pose();
                for (int i = 0; i < 100; i++) { game.Tick(); Thread.Sleep(5); }   // half a second more
                Assert.That(game.FromPoseDeg(held), Is.LessThan(1e-4), "the pose is held");
                Assert.That(game.FromPoseDeg(last), Is.LessThan(10), "the pose from just before the kill (a few frames of motion)");
                Assert.That(game.FromAnimatorDeg(), Is.GreaterThan(5), "not the Animator's pose");

                // 3. Restarted on the same port: the client finds it, the stream blends back in.
                var restart = Stopwatch.StartNew();
                server.Start();
                double listening = restart.Elapsed.TotalSeconds;
                double back = game.Until(() => game.Driver.Receiving && game.Driver.Weight >= 1, 30, "the stream after the restart");
                Console.WriteLine("liveness: stale timeout {0} s: SIGSTOP -> Receiving false {1:F3} s ({7:F3} s after the last frame), blended to the Animator {2:F3} s later; SIGCONT -> streaming {3:F3} s; SIGKILL -> Receiving false {4:F3} s; restart listening after {5:F1} s, streaming {6:F2} s after that",
                    stale, frozen, blendedOut, resumed, killed, listening, back, afterLastFrame);
                Assert.That(afterLastFrame, Is.InRange(stale, stale + 0.05), "Receiving false the game frame after the timeout");
                Assert.That(frozen, Is.LessThanOrEqualTo(stale + 0.25), "stale noticed late after SIGSTOP");
                Assert.That(frozen, Is.GreaterThanOrEqualTo(stale - 0.1), "stale before the timeout: was the server stopped?");
                Assert.That(blendedOut, Is.InRange(0.15, 0.3), "the 0.2 s blend");
                Assert.That(killed, Is.LessThanOrEqualTo(stale + 0.1), "stale noticed late after SIGKILL");
                Assert.That(client.Session.DecodeErrors, Is.EqualTo(0), client.Session.LastDecodeError);
                client.Stop();
            }
        }
    }
}
