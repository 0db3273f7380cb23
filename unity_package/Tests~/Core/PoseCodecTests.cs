// The compact pose encoding and its network plumbing (issue 26): sizes, round-trip error
// (< 0.2 deg required), versioning, garbage never throwing, no allocation, the sender's rate
// and skeleton, and a remote avatar through a jittery, lossy loopback "network" matching the
// local one.
using System;
using System.Collections.Generic;
using System.IO;
using NUnit.Framework;

namespace FipBridge.Tests
{
    [TestFixture]
    public class PoseCodecTests
    {
        const double Deg = Math.PI / 180;

        static FrameMessage Vector(string name)
        {
            return (FrameMessage)ProtocolDecoder.Decode(File.ReadAllBytes(Path.Combine(Trees.VectorsDir(), name + ".msgpack")));
        }

        static Quat RandomRotation(Random r)
        {
            // Uniform on the sphere of unit quaternions (Shoemake).
            double u1 = r.NextDouble(), u2 = r.NextDouble() * 2 * Math.PI, u3 = r.NextDouble() * 2 * Math.PI;
            double a = Math.Sqrt(1 - u1), b = Math.Sqrt(u1);
            return new Quat(b * Math.Cos(u3), a * Math.Sin(u2), a * Math.Cos(u2), b * Math.Sin(u3));
        }

        static FrameMessage RoundTrip(FrameMessage f, out int bytes)
        {
            var buf = new byte[PoseCodec.MaxPoseBytes];
            bytes = PoseCodec.Encode(f, buf, 0);
            var got = new FrameMessage { Performer = 5 };
            string error;
            Assert.That(PoseCodec.TryDecode(buf, 0, bytes, got, out error), Is.True, error);
            return got;
        }

        [Test]
        public void APoseIs128BytesAndComesBackWithinATenthOfADegree()
        {
            FrameMessage f = Vector("frame_unity");
            Assert.That(f.HasRootPosition, Is.True);
            var rng = new Random(26);
            double worst = 0, sum = 0, worstRoot = 0;
            int n = 0, bytes = 0;
            for (int trial = 0; trial < 2000; trial++)
            {
                for (int j = 0; j < 24; j++) f.Rotations[j] = RandomRotation(rng);
                f.RootPosition = new Vec3(rng.NextDouble() * 40 - 20, rng.NextDouble() * 2, rng.NextDouble() * 40 - 20);
                f.Seq = 4000000000L + trial;
                f.TimeUs = 86400L * 365 * 1000000 + trial * 16667;
                FrameMessage got = RoundTrip(f, out bytes);
                for (int j = 0; j < PoseCodec.Joints; j++)
                {
                    double e = Quat.Angle(got.Rotations[j], f.Rotations[j]) / Deg;
                    worst = Math.Max(worst, e);
                    sum += e;
                    n++;
                }
                Assert.That(got.Rotations[22], Is.EqualTo(Quat.Identity));
                Assert.That(got.Rotations[23], Is.EqualTo(Quat.Identity));
                worstRoot = Math.Max(worstRoot, (got.RootPosition - f.RootPosition).Length);
                Assert.That(got.Seq, Is.EqualTo(f.Seq));
                Assert.That(got.TimeUs, Is.EqualTo(f.TimeUs));
                Assert.That(got.Flags, Is.EqualTo(f.Flags));
                Assert.That(got.Performer, Is.EqualTo(5), "the receiver's own id is kept");
            }
            Console.WriteLine("pose codec: {0} bytes with root (the server's msgpack frame: {1}); 22 joints x {2} random rotations: worst {3:F4} deg, mean {4:F4} deg; root worst {5:F6} m",
                bytes, ProtocolEncoder.Encode(Vector("frame_unity")).Length, 2000, worst, sum / n, worstRoot);
            Assert.That(bytes, Is.EqualTo(128));
            Assert.That(worst, Is.LessThan(0.1), "required: < 0.2 deg");
            Assert.That(worstRoot, Is.LessThan(1e-4));
            f.HasRootPosition = false;
            FrameMessage noRoot = RoundTrip(f, out bytes);
            Assert.That(bytes, Is.EqualTo(119));
            Assert.That(noRoot.HasRootPosition, Is.False);
        }

        [Test]
        public void NearlyEqualComponentsAndBothSignsSurvive()
        {
            // Edges of smallest-three: components tied for largest, a negative largest (q and -q).
            var cases = new[] { new Quat(0.5, 0.5, 0.5, 0.5), new Quat(-0.5, 0.5, -0.5, 0.5), new Quat(0, 0, 0, -1),
                                new Quat(0.70710678, 0.70710678, 0, 0), new Quat(-1, 0, 0, 0), Quat.Identity };
            FrameMessage f = Vector("frame_no_root");
            int bytes;
            foreach (Quat q in cases)
            {
                for (int j = 0; j < 24; j++) f.Rotations[j] = q;
                FrameMessage got = RoundTrip(f, out bytes);
                for (int j = 0; j < PoseCodec.Joints; j++) Assert.That(Quat.Angle(got.Rotations[j], q) / Deg, Is.LessThan(0.1), q.ToString());
            }
        }

        [Test]
        public void OtherVersionsKindsAndLengthsAreRefusedNeverMisread()
        {
            var buf = new byte[PoseCodec.MaxPoseBytes];
            int n = PoseCodec.Encode(Vector("frame_unity"), buf, 0);
            var into = new FrameMessage();
            string error;
            var bad = (byte[])buf.Clone(); bad[0] = 2;
            Assert.That(PoseCodec.TryDecode(bad, 0, n, into, out error), Is.False);
            StringAssert.Contains("version 2", error);
            bad = (byte[])buf.Clone(); bad[1] = 9;
            Assert.That(PoseCodec.TryDecode(bad, 0, n, into, out error), Is.False);
            StringAssert.Contains("kind 9", error);
            bad = (byte[])buf.Clone(); bad[2] |= 4;
            Assert.That(PoseCodec.TryDecode(bad, 0, n, into, out error), Is.False);
            StringAssert.Contains("reserved", error);
            Assert.That(PoseCodec.TryDecode(buf, 0, n - 1, into, out error), Is.False);
            Assert.That(PoseCodec.TryDecode(buf, 0, 1, into, out error), Is.False);
            Assert.That(PoseCodec.TryDecode(buf, 120, 20, into, out error), Is.False, "past the end");
            // Random bytes: refused or decoded to unit quaternions, never an exception.
            var rng = new Random(1);
            int decoded = 0;
            for (int i = 0; i < 20000; i++)
            {
                bool shaped = i % 2 == 0;   // half of them with a pose's header and length
                var junk = new byte[shaped ? (i % 4 == 0 ? 128 : 119) : rng.Next(0, 160)];
                rng.NextBytes(junk);
                if (shaped) { junk[0] = PoseCodec.Version; junk[1] = PoseCodec.KindPose; junk[2] = (byte)(junk.Length == 128 ? 1 : 0); }
                if (!PoseCodec.TryDecode(junk, 0, junk.Length, into, out error)) continue;
                decoded++;
                for (int j = 0; j < 24; j++) Assert.That(into.Rotations[j].Norm, Is.EqualTo(1.0).Within(1e-9));
            }
            Assert.That(decoded, Is.GreaterThan(0), "some junk has a pose's shape");
        }

        [Test]
        public void TheSkeletonComesBackWithinATenthOfAMillimetre()
        {
            Vec3[] offsets = MissingBonesTests.HelloOffsets();
            var buf = new byte[PoseCodec.SkeletonBytes];
            Assert.That(PoseCodec.EncodeSkeleton(offsets, buf, 0), Is.EqualTo(146));
            var got = new Vec3[24];
            string error;
            Assert.That(PoseCodec.TryDecodeSkeleton(buf, 0, buf.Length, got, out error), Is.True, error);
            for (int j = 0; j < 24; j++) Assert.That((got[j] - offsets[j]).Length, Is.LessThan(1e-4));
            Assert.That(PoseCodec.KindOf(buf, 0, buf.Length), Is.EqualTo(PoseCodec.KindSkeleton));
        }

        [Test]
        public void EncodingAndReceivingAllocateNothing()
        {
            FrameMessage f = Vector("frame_unity");
            var buf = new byte[PoseCodec.MaxPoseBytes];
            var receiver = new PoseReceiver();
            Action<int> each = i =>
            {
                f.Seq = 100 + i;
                f.TimeUs = 1000000 + i * 33333L;
                int n = PoseCodec.Encode(f, buf, 0);
                receiver.Receive(buf, 0, n, 1.0 + i / 30.0);
            };
            for (int i = 0; i < 100; i++) each(i);
            long before = GC.GetAllocatedBytesForCurrentThread();
            for (int i = 100; i < 2100; i++) each(i);
            double perPose = (GC.GetAllocatedBytesForCurrentThread() - before) / 2000.0;
            Console.WriteLine("alloc: pose codec encode + receive into the buffer: {0:F2} B per pose", perPose);
            Assert.That(receiver.Received, Is.EqualTo(2100));
            Assert.That(perPose, Is.LessThan(AllocationTests.MaxBytesPerFrame));
        }

        sealed class Capture : IPoseTransport
        {
            public readonly List<byte[]> Sent = new List<byte[]>();
            public void Send(byte[] data, int offset, int count)
            {
                var copy = new byte[count];
                Array.Copy(data, offset, copy, 0, count);
                Sent.Add(copy);
            }
        }

        [Test]
        public void TheSenderKeepsItsRateSendsEachFrameOnceAndTheSkeletonNowAndThen()
        {
            var t = new Capture();
            var sender = new PoseSender(t) { RateHz = 30, SkeletonEverySeconds = 2 };
            var buffer = new PerformerBuffer(0, 0);
            Vec3[] offsets = MissingBonesTests.HelloOffsets();
            FrameMessage f = Vector("frame_unity");
            int poses = 0, skeletons = 0;
            for (int i = 0; i < 600; i++)   // 10 s of a 60 Hz stream, polled at 60 fps
            {
                double now = 10 + i / 60.0;
                f.Seq = i; f.TimeUs = i * 16667L;
                buffer.Push(f, now);
                sender.Poll(buffer, offsets, now);
                if (i % 2 == 1) sender.Poll(buffer, offsets, now + 0.001);   // polled twice: no duplicate
            }
            var seqs = new HashSet<long>();
            var into = new FrameMessage();
            string error;
            foreach (byte[] m in t.Sent)
            {
                if (PoseCodec.KindOf(m, 0, m.Length) == PoseCodec.KindSkeleton) { skeletons++; continue; }
                Assert.That(PoseCodec.TryDecode(m, 0, m.Length, into, out error), Is.True, error);
                Assert.That(seqs.Add(into.Seq), Is.True, "seq " + into.Seq + " sent twice");
                poses++;
            }
            Assert.That(poses, Is.EqualTo(300), "30 Hz for 10 s");
            Assert.That(skeletons, Is.EqualTo(5), "at 0, 2, 4, 6, 8 s");
            Assert.That(sender.BytesSent, Is.EqualTo(300 * 128 + 5 * 146));
            // Nothing fresh: nothing sent.
            int before = t.Sent.Count;
            sender.Poll(buffer, null, 10 + 600 / 60.0 + 1.0);
            Assert.That(t.Sent.Count, Is.EqualTo(before));
        }

        /// <summary>A network that delays each message 40-90 ms, reorders and loses 10%.</summary>
        sealed class Lossy : IPoseTransport
        {
            readonly Random _r = new Random(3);
            readonly List<KeyValuePair<double, byte[]>> _inFlight = new List<KeyValuePair<double, byte[]>>();
            public double Now;
            public void Send(byte[] data, int offset, int count)
            {
                if (_r.NextDouble() < 0.1) return;
                var copy = new byte[count];
                Array.Copy(data, offset, copy, 0, count);
                _inFlight.Add(new KeyValuePair<double, byte[]>(Now + 0.04 + 0.05 * _r.NextDouble(), copy));
            }
            public void Deliver(PoseReceiver to)
            {
                for (int i = _inFlight.Count - 1; i >= 0; i--)
                {
                    if (_inFlight[i].Key > Now) continue;
                    to.Receive(_inFlight[i].Value, 0, _inFlight[i].Value.Length, Now);
                    _inFlight.RemoveAt(i);
                }
            }
        }

        [Test]
        public void ARemoteAvatarFollowsTheLocalOneThroughAJitteryLossyNetwork()
        {
            // The local player's buffer (60 Hz stream, elbow swinging) -> PoseSender at 30 Hz ->
            // Lossy -> PoseReceiver (0.1 s delay) -> AvatarDriver on a second rig. The remote
            // elbow must trace the local one's motion 0.15 s later within 2 degrees (it swings at
            // up to 190 deg/s: 2 degrees is 10 ms).
            var local = new PerformerBuffer(0, 0) { StaleSeconds = 0.5 };
            var net = new Lossy();
            var sender = new PoseSender(net);
            var receiver = new PoseReceiver(0.1, 0.5);
            Vec3[] offsets = MissingBonesTests.HelloOffsets();
            var rig = MissingBonesTests.RigFrom(offsets, new[] { 12 }, Quat.Identity, Vec3.Zero);
            var r = new Retargeter(rig.Root, rig.Bones);
            r.CaptureRest();
            var driver = new AvatarDriver(r) { BlendSeconds = 0 };
            var options = new RetargetOptions();
            Func<double, double> swing = t => 60 * Math.Sin(2 * Math.PI * 0.5 * t);   // degrees, 0.5 Hz
            FrameMessage f = Vector("frame_no_root");
            double worst = 0;
            int compared = 0;
            for (int i = 0; i < 600; i++)
            {
                double now = 5 + i / 60.0;
                net.Now = now;
                for (int j = 0; j < 24; j++) f.Rotations[j] = Quat.Identity;
                f.Rotations[18] = Quat.AxisAngle(new Vec3(0, 1, 0), swing(now) * Deg);
                f.Seq = i; f.TimeUs = (long)(now * 1e6);
                local.Push(f, now);
                sender.Poll(local, offsets, now);
                net.Deliver(receiver);
                driver.Update(receiver.Buffer, now, 1 / 60.0, options, receiver.RestOffsets);
                if (i < 60) continue;   // the delay and the first skeleton
                Assert.That(driver.Receiving, Is.True, "frame " + i);
                // The remote pose is the local one DelaySeconds plus the fastest delivery ago
                // (40 ms, seen at the next 60 Hz tick: 50 ms).
                Quat want = r.Target(18, Pose(swing(now - 0.1 - 0.05) * Deg));
                worst = Math.Max(worst, Quat.Angle(rig.Bones[18].Rotation, want) / Deg);
                compared++;
            }
            Console.WriteLine("pose codec: remote avatar through 40-90 ms jitter, 10% loss, 30 Hz: worst {0:F2} deg from the local pose 0.15 s earlier over {1} frames ({2} poses received, {3} B/s sent)",
                worst, compared, receiver.Received, sender.BytesSent / 10.0);
            Assert.That(receiver.Rejected, Is.EqualTo(0), receiver.LastError);
            Assert.That(receiver.RestOffsets, Is.Not.Null);
            Assert.That(worst, Is.LessThan(2.0));
        }

        static Quat[] Pose(double elbowRad)
        {
            var q = MsgPackTests.Identity24();
            q[18] = Quat.AxisAngle(new Vec3(0, 1, 0), elbowRad);
            return q;
        }
    }
}
