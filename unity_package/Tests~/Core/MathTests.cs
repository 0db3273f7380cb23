// Quaternion math, the model -> Unity conversion, the jitter buffer's interpolation, the
// session's convention switching and the reconnect backoff. Clocks are passed in, so
// nothing here depends on timing.
using System;
using System.Collections.Generic;
using System.IO;
using NUnit.Framework;

namespace FipBridge.Tests
{
    [TestFixture]
    public class MathTests
    {
        internal static FrameMessage Frame(long seq, double angleDeg, bool root = true) { return FrameAt(seq, angleDeg, root); }

        const double Deg = Math.PI / 180;
        static readonly Vec3 X = new Vec3(1, 0, 0), Y = new Vec3(0, 1, 0), Z = new Vec3(0, 0, 1);

        static void Near(Vec3 a, Vec3 b, double tol = 1e-9) { Assert.That((a - b).Length, Is.LessThan(tol), a + " vs " + b); }
        static void Near(Quat a, Quat b, double tol = 1e-9) { Assert.That(Quat.Angle(a, b), Is.LessThan(tol), a + " vs " + b); }

        [Test]
        public void RotationsActLikeUnitysQuaternion()
        {
            // Unity: Quaternion.Euler(0, 90, 0) * Vector3.forward == Vector3.right.
            Near(Quat.AxisAngle(Y, 90 * Deg) * Z, X);
            Near(Quat.AxisAngle(X, 90 * Deg) * Y, Z);
            Near(Quat.AxisAngle(Z, 90 * Deg) * X, Y);
            // a * b applies b first.
            Quat a = Quat.AxisAngle(Y, 90 * Deg), b = Quat.AxisAngle(X, 90 * Deg);
            Near((a * b) * Y, a * (b * Y));
            Near(a * a.Conjugate(), Quat.Identity);
        }

        [Test]
        public void SlerpIsShortestAndUnit()
        {
            Quat q = Quat.AxisAngle(Y, 90 * Deg);
            Near(Quat.Slerp(Quat.Identity, q, 0.5), Quat.AxisAngle(Y, 45 * Deg));
            Near(Quat.Slerp(Quat.Identity, q, 0.0), Quat.Identity);
            Near(Quat.Slerp(Quat.Identity, q, 1.0), q);
            // -q is the same rotation: the path must not go the long way round.
            var negated = new Quat(-q.W, -q.X, -q.Y, -q.Z);
            Near(Quat.Slerp(Quat.Identity, negated, 0.5), Quat.AxisAngle(Y, 45 * Deg));
            // Nearly equal inputs take the lerp branch and stay unit.
            Quat tiny = Quat.AxisAngle(X, 1e-5);
            Assert.That(Quat.Slerp(Quat.Identity, tiny, 0.3).Norm, Is.EqualTo(1.0).Within(1e-12));
            Near(Quat.Slerp(Quat.Identity, tiny, 0.5), Quat.AxisAngle(X, 0.5e-5), 1e-9);
        }

        [Test]
        public void BadQuaternionsNeverComeOutAsNaN()
        {
            Assert.That(new Quat(0, 0, 0, 0).Normalized(), Is.EqualTo(Quat.Identity));
            Assert.That(new Quat(double.NaN, 0, 0, 0).Normalized(), Is.EqualTo(Quat.Identity));
            Assert.That(new Quat(2, 0, 0, 0).Normalized().W, Is.EqualTo(1.0));
        }

        [Test]
        public void MirrorXIsTheModelToUnityConversion()
        {
            // fip_bridge/body/frames.py: positions (-x, y, z), quaternions (w, x, -y, -z); the
            // mirrored rotation must act on mirrored vectors as the original acts on vectors.
            var rng = new Random(7);
            for (int i = 0; i < 50; i++)
            {
                var q = new Quat(rng.NextDouble() - .5, rng.NextDouble() - .5, rng.NextDouble() - .5, rng.NextDouble() - .5).Normalized();
                var v = new Vec3(rng.NextDouble(), rng.NextDouble(), rng.NextDouble());
                Near(q.MirrorX() * v.ModelToUnity(), (q * v).ModelToUnity());
                Near(q.MirrorX().MirrorX(), q);
            }
            Assert.That(new Quat(0.1, 0.2, 0.3, 0.4).MirrorX().ToString(), Is.EqualTo(new Quat(0.1, 0.2, -0.3, -0.4).ToString()));
        }

        [Test]
        public void YawIsTheHeadingPart()
        {
            Quat heading = Quat.AxisAngle(Y, 70 * Deg), tilt = Quat.AxisAngle(X, 20 * Deg);
            Near((heading * tilt).Yaw(), heading, 0.05);   // swing-twist: close, not exact
            Near(heading.Yaw(), heading);
        }

        // ---- PerformerBuffer ----

        static FrameMessage FrameAt(long seq, double angleDeg, bool root = true)
        {
            var f = new FrameMessage { Performer = 0, Seq = seq, TimeUs = seq * 1000000 / 60, Rotations = MsgPackTests.Identity24() };
            f.Rotations[18] = Quat.AxisAngle(Y, angleDeg * Deg);
            f.HasRootPosition = root;
            f.RootPosition = new Vec3(seq * 0.01, 0.9, 0);
            return f;
        }

        [Test]
        public void BufferInterpolatesAtTheDelayedTime()
        {
            var b = new PerformerBuffer(0, delaySeconds: 0.0);
            double lag = 0.050;   // every frame arrives 50 ms after its stamp
            for (int s = 0; s <= 10; s++) b.Push(FrameAt(s, s * 6.0), s / 60.0 + lag + (s % 3) * 0.004);
            var local = new Quat[24];
            Vec3 root; bool hasRoot; FrameMessage newest;
            // Half way between frames 7 and 8 (local clock = stamp + lag, the least-delayed arrival).
            double now = 7.5 / 60.0 + lag;
            b.DelaySeconds = 0;
            Assert.That(b.Sample(now, local, out root, out hasRoot, out newest), Is.True);
            // (stamps are whole microseconds, so "half way" is half way to within ~1e-5)
            Near(local[18], Quat.AxisAngle(Y, 45 * Deg), 1e-4);
            Near(root, new Vec3(0.075, 0.9, 0), 1e-5);
            Assert.That(newest.Seq, Is.EqualTo(10));
            // The same instant seen through a 2-frame delay is frame 5.5.
            b.DelaySeconds = 2 / 60.0;
            b.Sample(now, local, out root, out hasRoot, out newest);
            Near(local[18], Quat.AxisAngle(Y, 33 * Deg), 1e-4);
            // Past the newest frame the buffer holds it instead of extrapolating (for up to
            // StaleSeconds: StaleTests; off here to look a second past).
            b.DelaySeconds = 0;
            b.StaleSeconds = 0;
            Assert.That(b.Sample(now + 1.0, local, out root, out hasRoot, out newest), Is.True);
            Near(local[18], Quat.AxisAngle(Y, 60 * Deg), 1e-9);
            // Before the oldest it gives the oldest.
            b.Sample(-5, local, out root, out hasRoot, out newest);
            Near(local[18], Quat.Identity, 1e-9);
            Assert.That(b.FrameRate, Is.EqualTo(60.0).Within(1e-3));
        }

        [Test]
        public void BufferDropsLateFramesCountsGapsAndSurvivesRestarts()
        {
            var b = new PerformerBuffer(0);
            var local = new Quat[24];
            Vec3 root; bool hasRoot; FrameMessage newest;
            Assert.That(b.Sample(0, local, out root, out hasRoot, out newest), Is.False);
            b.Push(FrameAt(100, 0), 1.0);
            b.Push(FrameAt(103, 0), 1.05);   // 101, 102 lost
            b.Push(FrameAt(102, 0), 1.06);   // late: dropped
            b.Push(FrameAt(103, 0), 1.07);   // duplicate: dropped
            Assert.That(b.FramesMissed, Is.EqualTo(2));
            Assert.That(b.FramesOutOfOrder, Is.EqualTo(2));
            Assert.That(b.Count, Is.EqualTo(2));
            b.Push(FrameAt(0, 30), 5.0);     // the server restarted: seq and clock start over
            Assert.That(b.Resets, Is.EqualTo(1));
            Assert.That(b.Count, Is.EqualTo(1));
            b.Sample(5.0, local, out root, out hasRoot, out newest);
            Near(local[18], Quat.AxisAngle(Y, 30 * Deg), 1e-9);
            Assert.That(hasRoot, Is.True);
        }

        [Test]
        public void FramesWithoutRootHaveNoRoot()
        {
            var b = new PerformerBuffer(0, 0);
            b.Push(FrameAt(1, 0, root: false), 0);
            b.Push(FrameAt(2, 0, root: false), 1 / 60.0);
            var local = new Quat[24];
            Vec3 root; bool hasRoot; FrameMessage newest;
            b.Sample(0.5 / 60, local, out root, out hasRoot, out newest);
            Assert.That(hasRoot, Is.False);
        }

        // ---- FipSession ----

        [Test]
        public void SessionConvertsModelFramesOnceTheSubscribeIsAcknowledged()
        {
            var s = new FipSession();
            s.DelaySeconds = 0;
            var frame = FrameAt(1, 40);
            frame.RootPosition = new Vec3(0.3, 0.9, 0.1);
            byte[] bytes = ProtocolEncoder.Encode(frame);
            s.Receive(bytes, bytes.Length, 1.0);
            FrameMessage got = s.Buffer(0).Latest;
            Near(got.Rotations[18], frame.Rotations[18], 1e-6);    // unity: as sent

            SubscribeCommand sub = s.Subscribe(new SubscribeCommand { Convention = Protocol.Model });
            byte[] ack = ProtocolEncoder.Encode(new AckMessage { Id = sub.Id, Request = "subscribe" });
            s.Receive(ack, ack.Length, 1.01);
            Assert.That(s.Convention, Is.EqualTo(Protocol.Model));
            frame.Seq = 2; frame.TimeUs += 16667;
            bytes = ProtocolEncoder.Encode(frame);
            s.Receive(bytes, bytes.Length, 1.02);
            got = s.Buffer(0).Latest;
            Near(got.Rotations[18], frame.Rotations[18].MirrorX(), 1e-6);
            Near(got.RootPosition, new Vec3(-0.3, 0.9, 0.1), 1e-6);

            var events = s.DrainEvents();
            Assert.That(events.Count, Is.EqualTo(1));
            Assert.That(events[0], Is.TypeOf<AckMessage>());
        }

        [Test]
        public void SessionCountsBadMessagesAndKeepsGoing()
        {
            var s = new FipSession();
            var junk = new byte[] { 0x93, 0x01 };
            Assert.That(s.Receive(junk, junk.Length, 0), Is.Null);
            Assert.That(s.DecodeErrors, Is.EqualTo(1));
            StringAssert.StartsWith("bad_message", s.LastDecodeError);
            string hello = Path.Combine(Trees.VectorsDir(), "hello.msgpack");
            if (!File.Exists(hello)) return;
            byte[] h = File.ReadAllBytes(hello);
            Assert.That(s.Receive(h, h.Length, 0), Is.TypeOf<HelloMessage>());
            Assert.That(s.Hello.Joints, Is.EqualTo(Protocol.JointNames));
            Assert.That(s.Hello.Parents, Is.EqualTo(Protocol.Parents));
            Assert.That(s.Hello.HumanoidBones, Is.EqualTo(Protocol.HumanoidBones));
            Assert.That(s.PerformerIds.Count, Is.EqualTo(s.Hello.Performers.Count));
            Assert.That(Retargeter.PerformerHipsHeight(s.RestOffsets(s.Hello.Performers[0].Id)), Is.GreaterThan(0.7));
        }

        [Test]
        public void BackoffGrowsToItsCap()
        {
            var b = new Backoff { InitialSeconds = 0.25, Factor = 2, MaxSeconds = 8, Jitter = 0.2 };
            double[] want = { 0.25, 0.5, 1, 2, 4, 8, 8, 8 };
            for (int i = 0; i < want.Length; i++) Assert.That(b.Delay(i, 0.5), Is.EqualTo(want[i]).Within(1e-12));
            Assert.That(b.Delay(3, 0.0), Is.EqualTo(2 * 0.8).Within(1e-12));
            Assert.That(b.Delay(3, 0.999999), Is.EqualTo(2 * 1.2).Within(1e-5));
            Assert.That(b.Delay(1000, 0.5), Is.EqualTo(8));
        }

        [Test]
        public void TokenGoesIntoTheQuery()
        {
            Assert.That(FipWebSocketClient.WithToken("ws://127.0.0.1:8765/ws", "a b&c").AbsoluteUri,
                        Is.EqualTo("ws://127.0.0.1:8765/ws?token=a%20b%26c"));
            Assert.That(FipWebSocketClient.WithToken("ws://h:1/ws", null).AbsoluteUri, Is.EqualTo("ws://h:1/ws"));
            Assert.Throws<ArgumentException>(() => FipWebSocketClient.WithToken("http://h/ws", null));
        }
    }
}
